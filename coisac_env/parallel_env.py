"""CoISAC as a PettingZoo ParallelEnv: one agent per UAV plus a scheduler, one shared reward.

Agents ``uav_0 .. uav_{K-1}`` steer their own UAV from local observations; the ``scheduler``
picks each slot's delta from the global observation (the same vector as CoISAC-v0's). The
team reward, the slot mapping, the shields and the inner allocator are those of
:class:`coisac_env.gym_env.CoISACEnv` (same :class:`~coisac_env.sim.Simulator`).

``import coisac_env`` registers it in PettingZoo's registry (PettingZoo >= 1.27):
``pettingzoo.make("parallel", "CoISAC-v0", **kwargs)``; ``coisac_env.parallel_env(**kwargs)``
and :class:`CoISACParallelEnv` give the same env (the same keyword arguments as CoISAC-v0).

UAV agent spaces
----------------

Action ``Box(-1, 1, (2,))``: velocity in units of V_max (scaled back to the unit disc).
Observation ``Box((2K + 2M + 7,))`` (coordinates normalised as in CoISAC-v0; relative ones
divided by the same scale):

| Index              | Observation                                                 |
|--------------------|-------------------------------------------------------------|
| 0, 1               | own position, normalised                                    |
| 2, 3               | own end point minus own position, / scale                   |
| 4                  | ||q^F - q|| / ((N-1-n) V_max tau), 0 on the last slot        |
| 5 .. 2K+2          | other UAVs' positions minus own (in index order), / scale   |
| 2K+3 .. 2K+2M+2    | BS positions minus own, / scale                             |
| 2K+2M+3            | slot fraction n / (N - 1)                                   |
| 2K+2M+4            | remaining MI fraction                                       |
| 2K+2M+5            | own last log2(1 + gamma) / 20                               |
| 2K+2M+6            | last delta                                                  |

Scheduler: action ``Box(-1, 1, (1,))`` with delta = (a + 1) / 2; observation: CoISAC-v0's.

Global state
------------

``state()`` is the mission's global state as one vector, ``state_space`` its
``Box((6K + 2M + 3,), float32)``: exactly CoISAC-v0's observation of the same simulator
(every UAV's position, end point and reach ratio, the BS positions, the slot fraction, the
remaining MI fraction, every UAV's last log2(1 + gamma) / 20 and the last delta; the table in
:class:`coisac_env.gym_env.CoISACEnv`), which is also the scheduler's observation. Every
local observation is a function of it (tested), so a critic on the state (MAPPO,
:mod:`agents.mappo`) sees everything any agent sees. It is defined at any time after
``reset`` (after the last step it describes the finished mission: slot fraction past 1 is
clipped to 1, MI and last rates as they ended).

Actions
-------

:meth:`CoISACParallelEnv.step` takes a dict naming exactly the live agents (``env.agents``),
each action real numbers of exactly its space's shape with finite entries. A missing or
unknown agent, a wrong shape or dtype, or a NaN/inf entry raises
:class:`~coisac_env.errors.InputError` naming the agent (and the entry), before anything
changes: the episode goes on as if that call had not been made.
"""

from __future__ import annotations

import functools
import sys
import types
import warnings
from collections.abc import Mapping
from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from coisac_env import _step_kernels as _kernels
from coisac_env.errors import InputError
from coisac_env.gym_env import (
    POS_BOUND,
    ObservationLayout,
    action_array,
    action_to_controls,
    check_env_options,
    make_simulator,
    step_reward_one,
)
from coisac_env.info import info_rows
from coisac_env.plan import Plan
from coisac_env.scenario import Scenario
from coisac_env.sim import Randomizer, Simulator

__all__ = ["CoISACParallelEnv", "local_observations", "local_observation_space"]

SCHEDULER = "scheduler"


def local_observation_space(scenario: Scenario) -> spaces.Box:
    """The UAV agents' observation space (the table of the module docstring)."""
    return _local_space(scenario.num_uavs, scenario.num_bs)


def _local_space(k: int, m: int) -> spaces.Box:
    size = 2 * k + 2 * m + 7
    low = np.full(size, -POS_BOUND, dtype=np.float32)
    high = np.full(size, POS_BOUND, dtype=np.float32)
    low[4], high[4] = 0.0, 1.0
    low[-4:] = 0.0
    high[-4:] = [1.0, 1.0, 5.0, 1.0]
    return spaces.Box(low, high, dtype=np.float32)


def local_observations(sim: Simulator, layout: ObservationLayout) -> np.ndarray:
    """(E, K, 2K + 2M + 7) float32 local observations of every UAV of every environment (the
    table of the module docstring; one compiled loop, :func:`coisac_env._step_kernels.local_observation`)."""
    space = _local_bounds(sim.scenario)
    out = np.empty((sim.n_envs, sim.scenario.num_uavs, space[0].shape[0]), dtype=np.float32)
    _kernels.local_observation(
        sim.pos,
        sim.end,
        sim.bs,
        sim.slot,
        sim.mi_bits,
        sim.last_rate,
        sim.last_delta,
        layout.consts(sim),
        space[0],
        space[1],
        out,
    )
    return out


@functools.lru_cache(maxsize=16)
def _local_bounds_cached(k: int, m: int) -> tuple[np.ndarray, np.ndarray]:
    space = _local_space(k, m)
    return space.low, space.high


def _local_bounds(scenario: Scenario) -> tuple[np.ndarray, np.ndarray]:
    return _local_bounds_cached(scenario.num_uavs, scenario.num_bs)


class CoISACParallelEnv(ParallelEnv):
    """PettingZoo view of the CoISAC mission (see the module docstring for the spaces).

    Args: as :class:`coisac_env.gym_env.CoISACEnv` (``scenario``, ``mi_min_bits``, ``power``,
    ``mi_shield``, ``randomize``, ``render_mode``, ``replay``, ``replay_mode``,
    ``rate_scale``, ``separation_penalty``, ``mi_penalty``, ``channel_redraw``).

    Every agent receives the same team reward (CoISAC-v0's reward); ``infos`` carry
    CoISAC-v0's info for every agent; all agents terminate together after N steps and
    ``agents`` is emptied.
    """

    metadata = {"render_modes": ["rgb_array"], "name": "coisac_parallel_v0"}

    def __init__(
        self,
        scenario: str | Scenario = "paper-1",
        mi_min_bits: float | None = None,
        power: str = "optimized",
        mi_shield: bool = False,
        randomize: bool | Randomizer = False,
        render_mode: str | None = None,
        replay: Plan | dict | None = None,
        replay_mode: str = "powers",
        rate_scale: float | None = None,
        separation_penalty: float = 1.0,
        mi_penalty: float = 50.0,
        channel_redraw: str = "slot",
        **unknown: Any,
    ) -> None:
        check_env_options({
            "mi_min_bits": mi_min_bits, "power": power, "mi_shield": mi_shield, "randomize": randomize,
            "render_mode": render_mode, "replay": replay, "replay_mode": replay_mode, "rate_scale": rate_scale,
            "separation_penalty": separation_penalty, "mi_penalty": mi_penalty, "channel_redraw": channel_redraw,
            **unknown,
        })  # fmt: skip
        self.sim = make_simulator(scenario, 1, mi_min_bits, power, mi_shield, randomize, replay, replay_mode,
                                  channel_redraw=channel_redraw)  # fmt: skip
        sc = self.sim.scenario
        self.render_mode = render_mode
        self.rate_scale = 1.0 / (10.0 * sc.num_uavs) if rate_scale is None else float(rate_scale)
        self.separation_penalty = float(separation_penalty)
        self.mi_penalty = float(mi_penalty)
        self.layout = ObservationLayout(sc)
        self.uav_agents = [f"uav_{k}" for k in range(sc.num_uavs)]
        self.possible_agents = [*self.uav_agents, SCHEDULER]
        self.agents: list[str] = []
        # one space object per agent, built once (as the tutorial's cached space methods)
        local = local_observation_space(sc)
        self._observation_spaces = {a: local for a in self.uav_agents}
        self._observation_spaces[SCHEDULER] = spaces.Box(self.layout.low, self.layout.high, dtype=np.float32)
        self._action_spaces = {a: spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32) for a in self.uav_agents}
        self._action_spaces[SCHEDULER] = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        self.state_space = spaces.Box(self.layout.low, self.layout.high, dtype=np.float32)
        self._rng = np.random.default_rng()
        self._last = None

    def observation_space(self, agent: str) -> spaces.Box:
        return self._observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Box:
        return self._action_spaces[agent]

    def _observations(self) -> dict[str, np.ndarray]:
        local = local_observations(self.sim, self.layout)[0]
        obs = {a: local[k] for k, a in enumerate(self.uav_agents)}
        obs[SCHEDULER] = self.layout.build(self.sim)[0]
        return obs

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None):
        if options is not None and not isinstance(options, Mapping):
            raise InputError(f"reset: options must be a dict or None, got {type(options).__name__}")
        if options:
            # PettingZoo's own conformance tests (parallel_api_test, api_test) reset with
            # options={"options": 1} and require that to work, so this view warns instead of
            # raising InputError as the Gymnasium and SB3 views do (check_reset_options)
            warnings.warn(f"reset: options {sorted(map(str, options))} ignored: CoISAC takes no reset options "
                          "(the scenario, the budget and the randomization are constructor options)",
                          UserWarning, stacklevel=2)  # fmt: skip
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        self.sim.reset(rngs=self._rng)
        self.agents = list(self.possible_agents)
        self._last = None
        return self._observations(), {a: {} for a in self.agents}

    def _flat_action(self, actions: Mapping[str, Any]) -> np.ndarray:
        """The (2K + 1,) CoISAC-v0 action of a dict naming exactly the live agents (see the module docstring)."""
        if not isinstance(actions, Mapping):
            raise InputError(f"actions: expected a dict agent -> action, got {type(actions).__name__}")
        if not self.agents:
            raise InputError("actions: the episode is over (no live agents); call reset() first")
        for name in actions:
            if name not in self.agents:
                raise InputError(f"actions: unknown agent {name!r} (live agents: {', '.join(self.agents)})")
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise InputError(f"actions: no action for agent {missing[0]!r} (every live agent needs one)")
        k = len(self.uav_agents)
        flat = np.empty(2 * k + 1)
        for i, a in enumerate(self.uav_agents):
            flat[2 * i : 2 * i + 2] = action_array(actions[a], (2,), f"actions[{a!r}]")
        flat[2 * k] = action_array(actions[SCHEDULER], (1,), f"actions[{SCHEDULER!r}]")[0]
        return flat

    def _describe(self, i: int) -> str:
        k = len(self.uav_agents)
        return f"actions['uav_{i // 2}'][{i % 2}]" if i < 2 * k else f"actions[{SCHEDULER!r}][0]"

    def step(self, actions: dict[str, np.ndarray]):
        # every check before anything changes: a bad dict raises InputError and the episode goes on
        vel, delta = action_to_controls(self._flat_action(actions)[None], self.sim.scenario, self._describe)
        res = self.sim.step(vel, delta)
        self._last = res
        reward = step_reward_one(res, self.sim, self.rate_scale, self.separation_penalty, self.mi_penalty)
        done = bool(res.done[0])
        info = info_rows(self.sim, res)[0]  # CoISAC-v0's info (coisac_env.info)
        obs = self._observations()
        agents = self.agents
        rewards = {a: reward for a in agents}
        terms = {a: done for a in agents}
        truncs = {a: False for a in agents}
        infos = {a: dict(info) for a in agents}
        if done:
            self.agents = []
        return obs, rewards, terms, truncs, infos

    def state(self) -> np.ndarray:
        """(6K + 2M + 3,) float32 global state, in ``state_space`` (see the module docstring)."""
        return self.layout.build(self.sim)[0]

    def episode_plan(self, scheme: str = "env") -> Plan:
        return self.sim.episode_plan(0, scheme=scheme)

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        from coisac_env.render import render_frame

        return render_frame(self.sim, 0, self._last)

    def close(self) -> None:
        pass


class _CallableModule(types.ModuleType):
    """This module, callable: ``coisac_env.parallel_env(**kwargs)`` builds the env whether the
    name is the package's factory function or, once this module is imported (which binds the
    name to the module), the module itself."""

    def __call__(self, **kwargs: Any) -> CoISACParallelEnv:
        return CoISACParallelEnv(**kwargs)


sys.modules[__name__].__class__ = _CallableModule
