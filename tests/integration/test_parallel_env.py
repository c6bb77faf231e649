"""The PettingZoo view: API test, team reward, same simulator as CoISAC-v0."""

from __future__ import annotations

import numpy as np
from pettingzoo.test import parallel_api_test

import coisac_env
from coisac_env.gym_env import CoISACEnv


def test_parallel_api():
    parallel_api_test(coisac_env.parallel_env(power="uniform"), num_cycles=50)


def test_registered_with_pettingzoo():
    import pettingzoo

    env = pettingzoo.make("parallel", "CoISAC-v0", power="uniform", mi_min_bits=40.0)
    assert isinstance(env, coisac_env.CoISACParallelEnv)
    assert env.sim.power == "uniform" and env.sim.mi_min_bits == 40.0
    parallel_api_test(env, num_cycles=10)


def test_agents_spaces_and_episode():
    env = coisac_env.parallel_env(power="uniform", mi_shield=True)
    obs, infos = env.reset(seed=1)
    k = env.sim.scenario.num_uavs
    assert env.agents == [f"uav_{i}" for i in range(k)] + ["scheduler"]
    for a in env.agents:
        assert env.observation_space(a).contains(obs[a])
    steps = 0
    while env.agents:
        acts = {a: env.action_space(a).sample() for a in env.agents}
        obs, rew, term, trunc, infos = env.step(acts)
        assert len(set(rew.values())) == 1
        steps += 1
    assert steps == env.sim.num_slots
    plan = env.episode_plan()
    np.testing.assert_array_equal(plan.trajectory[-1], plan.scenario.end_xy)
    assert abs(plan.evaluate().sum_rate - infos["scheduler"]["episode_sum_rate"]) < 1e-9 * plan.evaluate().sum_rate


def test_same_transitions_as_gym_env():
    par = coisac_env.parallel_env(power="optimized")
    gym_env = CoISACEnv(power="optimized")
    par.reset(seed=0)
    gym_env.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(6):
        a = rng.uniform(-1, 1, size=2 * 3 + 1).astype(np.float32)
        acts = {f"uav_{i}": a[2 * i : 2 * i + 2] for i in range(3)} | {"scheduler": a[6:]}
        _, rew, _, _, _ = par.step(acts)
        gobs, grew, *_ = gym_env.step(a)
        assert rew["uav_0"] == grew
        np.testing.assert_array_equal(par.state(), gobs)
