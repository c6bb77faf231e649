"""Independent PPO with parameter sharing (IPPO): one SB3 PPO policy flies every UAV.

Training goes through :class:`coisac_env.vec.SharedUAVVecEnv`, the tested adapter from the
PettingZoo view to SB3's ``VecEnv`` (SuperSuit's SB3 path is broken): every UAV of every
game is one VecEnv slot, observing its local observation plus a one-hot agent id and
receiving the team reward; with the default ``scheduler="vote"`` each UAV's action has a
third entry and the slot's delta is (mean vote + 1) / 2. The PPO hyperparameters are those
of :mod:`agents.ppo` (the rollout per update is ``n_steps * n_games * K`` agent steps).

Both the actor and the critic read only the UAV's local observation (+ id): this is
"independent" PPO with shared weights. :mod:`agents.mappo` is the same actor with a
centralized critic on the PettingZoo env's global ``state()``.

Until issue 14 this algorithm was called ``mappo``; run folders of that time (a
``config.json`` with ``"algo": "mappo"`` and no ``"critic"`` entry) load as ``ippo``
(:func:`agents.model_file.read_run_config`).

Evaluation runs the trained shared policy on the PettingZoo env itself
(:class:`coisac_env.parallel_env.CoISACParallelEnv`): each ``uav_k`` acts on its local
observation (+ id), and the ``scheduler`` agent gets the mean vote, exactly the adapter's
mapping, so the episode plan is the parallel env's.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from coisac_env.plan import Plan
from coisac_env.scenario import Scenario

__all__ = ["make_shared_vec_env", "SharedPolicy", "agent_batch"]


def make_shared_vec_env(scenario: Scenario, n_games: int, seed: int = 0, **env_kwargs: Any):
    """The parameter-sharing VecEnv (``n_games * K`` slots), seeded, with episode statistics."""
    from stable_baselines3.common.vec_env import VecMonitor

    from coisac_env.vec import SharedUAVVecEnv

    env = SharedUAVVecEnv(n_games, scenario=scenario, **env_kwargs)
    env.seed(seed)
    return VecMonitor(env)


def agent_batch(obs: dict[str, np.ndarray], uav_agents: list[str], state: np.ndarray | None = None) -> np.ndarray:
    """(K, D) float32 policy inputs of the UAV agents: local observation, one-hot id, and
    (``state`` given, MAPPO) the global state after them."""
    k = len(uav_agents)
    ids = np.eye(k, dtype=np.float32)
    rows = [np.concatenate([obs[a], ids[i]]) for i, a in enumerate(uav_agents)]
    batch = np.stack(rows).astype(np.float32)
    if state is not None:
        batch = np.concatenate([batch, np.broadcast_to(np.asarray(state, np.float32), (k, len(state)))], axis=1)
    return batch


class SharedPolicy:
    """A shared-parameter SB3 model as a policy over the PettingZoo env.

    Attributes:
        name: label in tables.
        model: the SB3 model trained on :class:`coisac_env.vec.SharedUAVVecEnv`.
        env_kwargs: options of the parallel env (the MI shield, ...), set by the loader; a
            ``scheduler`` among them (the adapter's constant delta, when the policy has no
            vote) is the scheduler agent's action.
        learned: what :func:`agents.model_file.load_model` knows of the model, or None.
        with_state: the model's input ends with the global state (MAPPO's critic input).
    """

    with_state = False

    def __init__(self, model: Any, name: str = "ippo", learned: Any = None) -> None:
        self.model = model
        self.name = name
        self.env_kwargs: dict[str, Any] = {}
        self.learned = learned

    def check_scenario(self, scenario: Scenario) -> None:
        """Raise :class:`~coisac_env.errors.InputError` unless the model fits ``scenario`` (K, M, sizes)."""
        if self.learned is not None:
            self.learned.check_scenario(scenario, self.name)

    def actions(
        self,
        obs: dict[str, np.ndarray],
        uav_agents: list[str],
        scheduler: float | None = None,
        state: np.ndarray | None = None,
    ) -> dict[str, np.ndarray]:
        """Every agent's action: the shared policy for each UAV; for the scheduler the mean vote,
        or (a policy without a vote) the constant delta ``scheduler`` (default 0)."""
        batch = agent_batch(obs, uav_agents, state if self.with_state else None)
        act, _ = self.model.predict(batch, deterministic=True)
        act = np.clip(np.asarray(act, dtype=float), -1.0, 1.0)
        out = {a: act[i, :2] for i, a in enumerate(uav_agents)}
        if act.shape[-1] >= 3:
            out["scheduler"] = np.array([act[:, 2].mean()])
        else:
            out["scheduler"] = np.array([2.0 * (0.0 if scheduler is None else float(scheduler)) - 1.0])
        return out

    def run_episode(self, scenario: Scenario, episode: int, env_kwargs: dict[str, Any]) -> tuple[Plan, float]:
        """One deterministic episode on the parallel env: (episode plan, decision time in s)."""
        from coisac_env.parallel_env import CoISACParallelEnv

        self.check_scenario(scenario)
        env_kwargs = dict(env_kwargs)
        scheduler = env_kwargs.pop("scheduler", None)  # the adapter's option, not the parallel env's
        scheduler = None if scheduler == "vote" else scheduler
        env = CoISACParallelEnv(scenario=scenario, **env_kwargs)
        obs, _ = env.reset(seed=episode)
        uavs = [a for a in env.possible_agents if a.startswith("uav_")]
        spent = 0.0
        while env.agents:
            # the state is the critic's input: the actor ignores it, so it is not decision time
            state = env.state() if self.with_state else None
            start = time.perf_counter()
            actions = self.actions(obs, uavs, scheduler, state)
            spent += time.perf_counter() - start
            obs, _, _, _, _ = env.step(actions)
        return env.episode_plan(scheme=self.name), spent
