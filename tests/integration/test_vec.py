"""SB3 adapters: the batched VecEnv matches single envs; the parameter-sharing VecEnv works with SB3."""

from __future__ import annotations

import numpy as np
import pytest
from stable_baselines3.common.vec_env import DummyVecEnv

import coisac_env
from coisac_env.gym_env import CoISACEnv
from coisac_env.sim import Randomizer
from coisac_env.vec import SharedUAVVecEnv


@pytest.mark.parametrize(
    "kwargs",
    [
        {"power": "optimized"},
        {"power": "uniform", "randomize": True, "mi_shield": True},
        {"randomize": Randomizer(bs=True)},  # a BS layout per environment
    ],
)
def test_batched_matches_single_envs(kwargs):
    n = 3
    vec = coisac_env.make_vec(n, **kwargs)
    ref = DummyVecEnv([lambda: CoISACEnv(**kwargs) for _ in range(n)])
    vec.seed(11)
    ref.seed(11)
    np.testing.assert_array_equal(vec.reset(), ref.reset())
    rng = np.random.default_rng(0)
    num_slots = vec.sim.num_slots
    for t in range(num_slots + 3):  # crosses an auto-reset
        a = rng.uniform(-1, 1, size=(n, vec.action_space.shape[0])).astype(np.float32)
        o1, r1, d1, i1 = vec.step(a)
        o2, r2, d2, i2 = ref.step(a)
        np.testing.assert_allclose(o1, o2, rtol=0, atol=1e-6)
        np.testing.assert_allclose(r1, r2, rtol=1e-6, atol=1e-9)
        np.testing.assert_array_equal(d1, d2)
        for a_, b_ in zip(i1, i2, strict=True):
            assert a_["sum_rate"] == pytest.approx(b_["sum_rate"], rel=1e-12)
            assert a_["mi_bits"] == pytest.approx(b_["mi_bits"], rel=1e-12, abs=1e-12)
            if "terminal_observation" in b_:
                np.testing.assert_allclose(a_["terminal_observation"], b_["terminal_observation"], atol=1e-6)
        assert d1.all() == (t == num_slots - 1)


def test_batched_episode_plan_reproduces_totals():
    vec = coisac_env.make_vec(2, power="optimized")
    vec.reset()
    rng = np.random.default_rng(1)
    for _ in range(vec.sim.num_slots - 1):
        vec.step(rng.uniform(-1, 1, size=(2, 7)).astype(np.float32))
    for g in range(2):
        plan = vec.episode_plan(g)
        ev = plan.evaluate()
        assert abs(ev.sum_rate - vec.sim.total_rate[g]) <= 1e-9 * ev.sum_rate


@pytest.mark.parametrize("scheduler", ["vote", 0.1, lambda obs: np.full(len(obs), 0.2)])
def test_shared_uav_vecenv(scheduler):
    env = SharedUAVVecEnv(n_games=2, scheduler=scheduler, power="uniform")
    obs = env.reset()
    assert obs.shape == (6, env.observation_space.shape[0])
    assert env.observation_space.contains(obs[0])
    for _ in range(env.sim.num_slots):
        acts = np.stack([env.action_space.sample() for _ in range(env.num_envs)])
        obs, rew, done, infos = env.step(acts)
        assert np.all(rew[:3] == rew[0]) and np.all(rew[3:] == rew[3])
    assert done.all() and "terminal_observation" in infos[0]
    assert env.observation_space.contains(obs[0])


def test_ppo_learns_a_few_steps_on_both_adapters():
    from stable_baselines3 import PPO

    for env in (coisac_env.make_vec(2, power="uniform"), SharedUAVVecEnv(n_games=1, power="uniform")):
        PPO("MlpPolicy", env, n_steps=40, batch_size=40, n_epochs=1, seed=0, device="cpu").learn(total_timesteps=80)


def test_threaded_batch_matches_single_envs():
    """20 environments take the threaded kernels (allocators from 16 envs, sensing arrays from
    65,536 numbers; two threads forced, whatever the load on the machine); their transitions
    are the single envs' (which run the serial ones)."""
    from coisac_env import _allocation_kernels, _kernel_calls

    n = 20
    assert n >= _allocation_kernels.PARALLEL_FROM
    vec = coisac_env.make_vec(n, mi_shield=True)
    ref = [CoISACEnv(mi_shield=True) for _ in range(n)]
    obs = vec.reset()
    np.testing.assert_array_equal(obs, np.stack([e.reset()[0] for e in ref]))
    rng = np.random.default_rng(1)
    for _ in range(6):
        a = rng.uniform(-1, 1, size=(n, vec.action_space.shape[0])).astype(np.float32)
        with _kernel_calls.threads(2):
            o1, r1, _, i1 = vec.step(a)
        steps = [e.step(a[i]) for i, e in enumerate(ref)]
        np.testing.assert_array_equal(o1, np.stack([s[0] for s in steps]))
        np.testing.assert_array_equal(r1, np.array([s[1] for s in steps], dtype=np.float32))
        np.testing.assert_array_equal([i["sum_rate"] for i in i1], [s[4]["sum_rate"] for s in steps])
    assert _kernel_calls._started


def _step_in_child(queue):
    vec = coisac_env.make_vec(32)
    vec.reset()
    queue.put(vec.step(np.zeros((32, vec.action_space.shape[0]), np.float32))[1])


def test_a_process_forked_after_threaded_steps_still_steps():
    """GNU OpenMP is not fork-safe: a child forked after threaded kernels ran takes the serial
    ones (coisac_env._kernel_calls) instead of being terminated, with the same numbers."""
    import multiprocessing

    from coisac_env import _kernel_calls

    vec = coisac_env.make_vec(32)
    vec.reset()
    with _kernel_calls.threads(2):  # threads start here, whatever the load on the machine
        parent = vec.step(np.zeros((32, vec.action_space.shape[0]), np.float32))[1]
    assert _kernel_calls._started
    ctx = multiprocessing.get_context("fork")
    queue = ctx.Queue()
    child = ctx.Process(target=_step_in_child, args=(queue,))
    child.start()
    child.join(120)
    assert child.exitcode == 0
    np.testing.assert_array_equal(queue.get(timeout=5), parent)
