"""The ecosystem's contracts: Gymnasium's vector entry point, PettingZoo's AEC conversion and
state, reset options, SB3's ``indices`` and ``reset_infos``."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from pettingzoo.test import api_test, parallel_api_test
from pettingzoo.utils import parallel_to_aec

import coisac_env
from coisac_env.errors import InputError
from coisac_env.gym_env import CoISACEnv
from coisac_env.parallel_env import CoISACParallelEnv
from coisac_env.scenario import get_scenario
from coisac_env.vec import CoISACVecEnv, SharedUAVVecEnv
from coisac_env.vector import CoISACVectorEnv


def small(**kw):
    return get_scenario("paper-1", **{"num_slots": 6, "mi_min_bits": 5.0, "codebook.q": 3, "codebook.l": 4, **kw})


# --- Gymnasium vector env ----------------------------------------------------------------------


def test_make_vec_uses_the_batched_simulator():
    env = gym.make_vec("CoISAC-v0", num_envs=3, vectorization_mode="vector_entry_point", scenario=small())
    assert isinstance(env.unwrapped, CoISACVectorEnv) and env.unwrapped.sim.n_envs == 3
    obs, info = env.reset(seed=0)
    assert obs.shape == (3, 6 * 3 + 2 * 3 + 3) and env.observation_space.contains(obs)
    assert env.single_action_space.shape == (7,) and env.action_space.shape == (3, 7)
    assert info["mi_bits"].shape == (3,) and info["_mi_bits"].all()


@pytest.mark.parametrize("kwargs", [{}, {"mi_shield": True, "randomize": True}, {"power": "uniform"}])
def test_vector_env_matches_sync_vector_env_of_single_envs(kwargs):
    """Same observations, rewards, terminations and infos as SyncVectorEnv of n CoISAC-v0 envs
    (NEXT_STEP autoreset), over two and a half episodes."""
    n, sc = 3, small()
    mine = gym.make_vec("CoISAC-v0", num_envs=n, vectorization_mode="vector_entry_point", scenario=sc, **kwargs)
    ref = gym.vector.SyncVectorEnv([lambda: CoISACEnv(scenario=sc, **kwargs) for _ in range(n)])
    assert mine.metadata["autoreset_mode"] == ref.metadata["autoreset_mode"]
    a, ia = mine.reset(seed=11)
    b, ib = ref.reset(seed=11)
    rng = np.random.default_rng(0)
    ends = 0
    for _ in range(2 * (sc.num_slots + 1) + 3):
        np.testing.assert_array_equal(a, b)
        assert set(ia) == set(ib)
        for key in ib:
            np.testing.assert_allclose(np.asarray(ia[key], dtype=float), np.asarray(ib[key], dtype=float),
                                       rtol=1e-12, atol=0, err_msg=key)  # fmt: skip
        action = rng.uniform(-1.2, 1.2, (n, 7)).astype(np.float32)
        a, ra, ta, ua, ia = mine.step(action)
        b, rb, tb, ub, ib = ref.step(action)
        np.testing.assert_allclose(ra, rb, rtol=1e-12, atol=1e-15)
        np.testing.assert_array_equal(ta, tb)
        np.testing.assert_array_equal(ua, ub)
        ends += int(ta.all())
    assert ends == 2


def test_vector_env_checks_actions_and_seeds():
    env = CoISACVectorEnv(2, scenario=small())
    with pytest.raises(InputError, match="reset"):
        env.step(np.zeros((2, 7)))
    env.reset(seed=[3, None])
    with pytest.raises(InputError, match="shape"):
        env.step(np.zeros(14))
    bad = np.zeros((2, 7))
    bad[1, 6] = np.nan
    with pytest.raises(InputError, match="env 1, entry 6"):
        env.step(bad)
    with pytest.raises(InputError, match="seeds"):
        env.reset(seed=[1, 2, 3])
    with pytest.raises(InputError, match="num_envs"):
        CoISACVectorEnv(0)


# --- reset options -------------------------------------------------------------------------------


def test_reset_options_are_rejected_by_the_gymnasium_views():
    for env in (CoISACEnv(scenario=small()), CoISACVectorEnv(2, scenario=small())):
        env.reset(seed=0, options=None)
        env.reset(seed=0, options={})
        with pytest.raises(InputError, match=r"options\['start'\]"):
            env.reset(seed=0, options={"start": [0, 0]})
        with pytest.raises(InputError, match="dict"):
            env.reset(seed=0, options=[1])


def test_reset_options_are_rejected_by_the_sb3_adapters_before_anything_changes():
    for env in (CoISACVecEnv(2, scenario=small()), SharedUAVVecEnv(2, scenario=small())):
        env.seed(1)
        first = env.reset()
        env.set_options({"mi_min_bits": 3})
        with pytest.raises(InputError, match=r"env 0: options\['mi_min_bits'\]"):
            env.reset()
        env.set_options(None)
        env.seed(1)
        np.testing.assert_array_equal(env.reset(), first)


def test_parallel_env_warns_about_reset_options():
    env = CoISACParallelEnv(scenario=small())
    with pytest.warns(UserWarning, match="ignored"):
        env.reset(seed=0, options={"start": 1})
    with pytest.raises(InputError, match="dict"):
        env.reset(seed=0, options=3)


# --- PettingZoo ---------------------------------------------------------------------------------


def test_parallel_to_aec_passes_the_aec_api_test():
    api_test(parallel_to_aec(coisac_env.parallel_env(scenario=small(), power="uniform")), num_cycles=30)
    parallel_api_test(coisac_env.parallel_env(scenario=small(), power="uniform"), num_cycles=30)


def test_aec_episode_is_the_parallel_episode():
    """The AEC view, agent by agent, plays the same mission as the parallel env given the same actions."""
    sc = small()
    par = CoISACParallelEnv(scenario=sc)
    aec = parallel_to_aec(CoISACParallelEnv(scenario=sc))
    obs, _ = par.reset(seed=2)
    aec.reset(seed=2)
    rng = np.random.default_rng(5)
    total_par, total_aec = 0.0, 0.0
    while par.agents:
        actions = {a: rng.uniform(-1, 1, par.action_space(a).shape).astype(np.float32) for a in par.agents}
        for agent in par.agents:
            np.testing.assert_array_equal(aec.observe(agent), obs[agent])
        for _ in range(len(par.agents)):
            agent = aec.agent_selection
            aec.step(actions[agent])
        obs, rewards, *_ = par.step(actions)
        total_par += rewards["uav_0"]
        total_aec += aec.rewards["uav_0"]
    assert total_aec == pytest.approx(total_par, rel=1e-12)
    np.testing.assert_array_equal(aec.unwrapped.episode_plan().trajectory, par.episode_plan().trajectory)


def test_state_space_and_state():
    """state() is CoISAC-v0's observation of the same mission, inside state_space, and every
    local observation is a function of it (here: each UAV's own position is in it)."""
    sc = small()
    par = CoISACParallelEnv(scenario=sc, randomize=True)
    single = CoISACEnv(scenario=sc, randomize=True)
    obs, _ = par.reset(seed=4)
    o, _ = single.reset(seed=4)
    assert par.state_space.shape == (27,)
    rng = np.random.default_rng(0)
    k = sc.num_uavs
    while par.agents:
        s = par.state()
        np.testing.assert_array_equal(s, o)
        assert par.state_space.contains(s)
        for i in range(k):
            np.testing.assert_array_equal(obs[f"uav_{i}"][:2], s[2 * i : 2 * i + 2])
        flat = rng.uniform(-1, 1, 2 * k + 1).astype(np.float32)
        actions = {f"uav_{i}": flat[2 * i : 2 * i + 2] for i in range(k)}
        actions["scheduler"] = flat[-1:]
        obs, *_ = par.step(actions)
        o, *_ = single.step(flat)
    assert par.state_space.contains(par.state())  # defined after the end too


# --- SB3 adapters: indices and reset_infos ------------------------------------------------------


def test_sb3_adapter_reset_infos_follow_every_reset():
    sc = small()
    env = CoISACVecEnv(2, scenario=sc, mi_shield=True)
    env.seed(0)
    env.reset()
    assert env.reset_infos == [{"mi_bits": 0.0, "mi_remaining_bits": 5.0, "episode_sum_rate": 0.0}] * 2
    for _ in range(sc.num_slots - 1):
        env.step(np.zeros((2, 7), dtype=np.float32))
    assert env.reset_infos[0]["mi_bits"] == 0.0  # not touched until the next reset
    _, _, done, infos = env.step(np.zeros((2, 7), dtype=np.float32))
    assert done.all() and infos[0]["mi_bits"] >= 5.0 - 1e-9  # the finished episode's
    assert env.reset_infos == [{"mi_bits": 0.0, "mi_remaining_bits": 5.0, "episode_sum_rate": 0.0}] * 2
    shared = SharedUAVVecEnv(2, scenario=sc)
    shared.seed(0)
    shared.reset()
    assert len(shared.reset_infos) == 6 and shared.reset_infos[5]["mi_remaining_bits"] == 5.0


def test_sb3_adapters_honour_indices():
    sc = small()
    env = CoISACVecEnv(3, scenario=sc, randomize=True)
    env.seed(7)
    env.reset()
    scenarios = env.env_method("episode_scenario")
    assert len(scenarios) == 3 and len({s.start_m for s in scenarios}) == 3  # each env its own layout
    assert env.env_method("episode_scenario", indices=[2]) == [scenarios[2]]
    assert env.env_method("episode_scenario", indices=1) == [scenarios[1]]
    plans = env.env_method("episode_plan", indices=[0, 2], scheme="x")
    assert [p.scenario for p in plans] == [scenarios[0], scenarios[2]] and plans[1].scheme == "x"
    with pytest.raises(InputError, match="not a per-environment method"):
        env.env_method("reset", indices=[0])
    assert env.get_attr("rate_scale", indices=[0, 1]) == [env.rate_scale] * 2
    env.set_attr("mi_penalty", 10.0)
    assert env.mi_penalty == 10.0
    with pytest.raises(InputError, match="shared"):
        env.set_attr("mi_penalty", 1.0, indices=[1])
    shared = SharedUAVVecEnv(2, scenario=sc, randomize=True)
    shared.seed(3)
    shared.reset()
    games = shared.env_method("episode_scenario")
    assert len(games) == 6 and games[0] == games[2] and games[3] == games[5] and games[0] != games[3]


# --- one info builder ------------------------------------------------------------------------


@pytest.mark.parametrize("kwargs", [{}, {"mi_shield": True}])
def test_every_view_gives_the_same_info(kwargs):
    """CoISAC-v0, the PettingZoo env (every agent), both SB3 VecEnvs and the Gymnasium vector
    env report the same info keys (coisac_env.info.STEP_INFO_KEYS) with the same values."""
    from coisac_env.info import RESET_INFO_KEYS, STEP_INFO_KEYS

    sc = small()
    k = sc.num_uavs
    gym_env = CoISACEnv(scenario=sc, **kwargs)
    par = CoISACParallelEnv(scenario=sc, **kwargs)
    vec = CoISACVecEnv(1, scenario=sc, **kwargs)
    vector = CoISACVectorEnv(1, scenario=sc, **kwargs)
    shared = SharedUAVVecEnv(1, scheduler=0.5, scenario=sc, **kwargs)
    _, info = gym_env.reset(seed=3)
    par.reset(seed=3)
    vec.seed(3)
    vec.reset()
    _, vinfo = vector.reset(seed=3)
    shared.seed(3)
    shared.reset()
    assert tuple(info) == RESET_INFO_KEYS == tuple(vec.reset_infos[0]) == tuple(shared.reset_infos[0])
    assert all(vinfo[key][0] == info[key] for key in RESET_INFO_KEYS)
    rng = np.random.default_rng(1)
    for _ in range(sc.num_slots):
        a = rng.uniform(-1, 1, 2 * k + 1).astype(np.float32)
        a[-1] = 0.0  # delta 0.5, the shared VecEnv's fixed scheduler
        _, _, _, _, info = gym_env.step(a)
        _, _, _, _, pinfos = par.step({**{f"uav_{i}": a[2 * i : 2 * i + 2] for i in range(k)}, "scheduler": a[-1:]})
        vec.step_async(a[None])
        _, _, _, vinfos = vec.step_wait()
        _, _, _, _, vinfo = vector.step(a[None])
        shared.step_async(a[: 2 * k].reshape(k, 2))
        _, _, _, sinfos = shared.step_wait()
        assert tuple(info) == STEP_INFO_KEYS
        views = [*pinfos.values(), vinfos[0], {key: vinfo[key][0] for key in STEP_INFO_KEYS}, *sinfos]
        for view in views:
            for key in STEP_INFO_KEYS:
                np.testing.assert_array_equal(view[key], info[key], err_msg=key)
        assert [s["agent"] for s in sinfos] == [f"uav_{i}" for i in range(k)]
        assert all(type(info[key]) is bool for key in ("separation_violation", "speed_violation"))
        assert type(info["slot"]) is int and info["rate_per_uav"].shape == (k,)
