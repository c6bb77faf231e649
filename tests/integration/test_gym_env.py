"""CoISAC-v0: checkers, determinism, safety, episode plans, replay."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import coisac_env  # noqa: F401  (registers CoISAC-v0)
from coisac_env.errors import InputError
from coisac_env.gym_env import CoISACEnv
from coisac_env.plan import straight_plan
from coisac_env.scenario import get_scenario


@pytest.mark.parametrize("kwargs", [{}, {"power": "uniform", "mi_shield": True, "randomize": True}])
def test_gymnasium_checker(kwargs):
    check_env(gym.make("CoISAC-v0", **kwargs).unwrapped, skip_render_check=False)


def test_sb3_checker():
    sb3_check_env(gym.make("CoISAC-v0", power="uniform"), warn=True)


def _rollout(env, seed, steps=None):
    obs, _ = env.reset(seed=seed)
    env.action_space.seed(seed)
    out = [obs]
    done = False
    while not done:
        obs, r, term, trunc, info = env.step(env.action_space.sample())
        out += [obs, np.array([r])]
        done = term or trunc
    return np.concatenate([np.ravel(x) for x in out]), info


def test_same_seed_same_rollout():
    a = gym.make("CoISAC-v0", randomize=True, mi_shield=True)
    b = gym.make("CoISAC-v0", randomize=True, mi_shield=True)
    xa, _ = _rollout(a, 7)
    xb, _ = _rollout(b, 7)
    np.testing.assert_array_equal(xa, xb)
    xc, _ = _rollout(a, 8)
    assert xa.shape != xc.shape or not np.array_equal(xa, xc)


@pytest.mark.parametrize("seed", range(8))
def test_random_episodes_end_on_the_end_points(seed):
    env = gym.make("CoISAC-v0", power="uniform", randomize=seed % 2 == 1)
    _, info = _rollout(env, seed)
    plan = env.unwrapped.episode_plan()
    sim = env.unwrapped.sim
    assert int(sim.slot[0]) == plan.scenario.num_slots
    np.testing.assert_array_equal(plan.trajectory[-1], plan.scenario.end_xy)
    np.testing.assert_array_equal(plan.trajectory[0], plan.scenario.start_xy)
    bad = {v.constraint for v in plan.evaluate().violations}
    assert not bad & {"start", "end", "speed", "comm_power", "sensing_energy", "delta"}
    assert info["speed_violation"] is False


@pytest.mark.parametrize("power", ["optimized", "uniform"])
def test_episode_plan_evaluates_to_episode_totals(power):
    env = gym.make("CoISAC-v0", power=power)
    _, info = _rollout(env, 3)
    plan = env.unwrapped.episode_plan()
    ev = plan.evaluate()
    assert abs(ev.sum_rate - info["episode_sum_rate"]) <= 1e-9 * ev.sum_rate
    assert abs(ev.radar_mi - info["mi_bits"]) <= 1e-9 * ev.radar_mi
    assert plan.to_dict()["format"] == "coisac-plan/1"


def test_reward_and_info():
    env = CoISACEnv(power="uniform")
    env.reset(seed=0)
    a = env.action_space.sample()
    _, r, _, _, info = env.step(a)
    expected = env.rate_scale * info["sum_rate"] - info["separation_m"] / env.scenario.d_min_m
    assert r == pytest.approx(expected, rel=1e-12)
    assert info["sum_rate"] == pytest.approx(info["rate_per_uav"].sum(), rel=1e-12)
    for key in ("mi_bits", "mi_slot_bits", "delta", "shield_m", "separation_violation", "mi_shortfall_bits"):
        assert key in info


@pytest.mark.parametrize("mode", ["powers", "full"])
def test_replaying_straight_plan_reproduces_evaluate(mode):
    sc = get_scenario("paper-1")
    plan = straight_plan(sc)
    env = gym.make("CoISAC-v0", replay=plan, replay_mode=mode)
    env.reset(seed=0)
    done = False
    n = 0
    while not done:
        nxt = plan.trajectory[min(n + 1, sc.num_slots - 1)]
        _, _, done, _, info = env.step(env.unwrapped.action_for(nxt, plan.delta[n]))
        n += 1
    ev = plan.evaluate()
    assert abs(info["episode_sum_rate"] - ev.sum_rate) <= 1e-9 * ev.sum_rate
    assert abs(info["mi_bits"] - ev.radar_mi) <= 1e-9 * ev.radar_mi


def test_render_rgb_array():
    env = gym.make("CoISAC-v0", power="uniform", render_mode="rgb_array")
    env.reset(seed=0)
    for _ in range(3):
        env.step(env.action_space.sample())
    img = env.render()
    assert img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 3


def _pixels_near(img: np.ndarray, rgb: tuple[int, int, int], tol: int = 40) -> int:
    return int((np.abs(img.astype(int) - np.array(rgb)).max(axis=-1) <= tol).sum())


def test_render_draws_the_trajectory_and_the_mi_bar():
    """UAV 0's path (tab:blue) lengthens as it flies and the MI bar (tab:orange until the budget
    is met) fills as MI is collected; a frame is a picture of the state, not a constant."""
    env = gym.make("CoISAC-v0", power="uniform", render_mode="rgb_array")
    env.reset(seed=0)
    blue, orange = (31, 119, 180), (255, 127, 14)
    first = env.render()
    action = np.zeros(env.action_space.shape, np.float32)
    action[0] = 1.0  # UAV 0 flies +x at V_max
    action[-1] = 0.0  # delta = 0.5: MI accumulates
    frames = [first]
    for _ in range(8):
        env.step(action)
        frames.append(env.render())
    assert not np.array_equal(frames[0], frames[-1])
    assert _pixels_near(frames[-1], blue) > _pixels_near(frames[0], blue) + 50
    assert 0 < env.unwrapped.sim.mi_bits[0] < env.unwrapped.sim.mi_min_bits
    assert _pixels_near(frames[-1], orange) > _pixels_near(frames[1], orange) > _pixels_near(frames[0], orange)


def test_randomize_takes_the_randomizer_s_fields_as_an_object():
    """``randomize={"bs": true, ...}`` (the JSON form of --env-opt) moves the BSs, as Randomizer(bs=True) does."""
    from coisac_env.sim import Randomizer

    opts = {"bs": True, "bs_jitter_m": 80.0, "jitter_m": 10}
    a = gym.make("CoISAC-v0", randomize=opts).unwrapped
    b = gym.make("CoISAC-v0", randomize=Randomizer(jitter_m=10, bs=True, bs_jitter_m=80.0)).unwrapped
    a.reset(seed=4)
    b.reset(seed=4)
    nominal = a.sim.base_scenario.bs_xy
    np.testing.assert_array_equal(a.sim.bs[0], b.sim.bs[0])
    moved = np.abs(a.sim.bs[0] - nominal)
    assert moved.max() > 0 and moved.max() <= 80.0
    assert np.abs(a.sim.pos[0] - a.sim.base_scenario.start_xy).max() <= 10.0


@pytest.mark.parametrize(
    "value, field",
    [({"bs": 1}, r"randomize\.bs"), ({"bs_jitter_m": -1}, r"randomize\.bs_jitter_m"),
     ({"jitter_m": float("nan")}, r"randomize\.jitter_m"), ({"max_tries": 0}, r"randomize\.max_tries"),
     ({"k": [2, 3]}, r"randomize\.k: unknown"), ("yes", "randomize")],
)  # fmt: skip
def test_bad_randomize_fields_are_named(value, field):
    with pytest.raises(InputError, match=field):
        gym.make("CoISAC-v0", randomize=value)
