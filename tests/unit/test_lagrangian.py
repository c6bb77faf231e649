"""PPO-Lagrangian's VecEnv wrapper: the shaped reward and the dual update, by hand."""

from __future__ import annotations

import numpy as np
import pytest

import coisac_env
from agents.lagrangian import LagrangianConfig, LagrangianVecEnv
from coisac_env.errors import InputError
from coisac_env.scenario import get_scenario

SC = get_scenario("paper-1")


def _pair(n_envs=2, **cfg):
    """The same env twice: plain and wrapped (same seed, same actions)."""
    plain = coisac_env.make_vec(n_envs, scenario=SC, power="uniform", mi_penalty=0.0, mi_min_bits=60.0)
    inner = coisac_env.make_vec(n_envs, scenario=SC, power="uniform", mi_penalty=0.0, mi_min_bits=60.0)
    for e in (plain, inner):
        e.seed(0)
    return plain, LagrangianVecEnv(inner, 60.0, LagrangianConfig(**cfg))


def test_reward_is_the_env_reward_plus_lambda_times_the_slot_mi():
    plain, lag = _pair(lambda_init=7.5, update_episodes=1000)
    plain.reset(), lag.reset()
    rng = np.random.default_rng(0)
    for _ in range(SC.num_slots):
        a = rng.uniform(-1, 1, size=(2, 2 * SC.num_uavs + 1)).astype(np.float32)
        _, r0, _, infos = plain.step(a)
        _, r1, _, _ = lag.step(a)
        mi = np.array([i["mi_slot_bits"] for i in infos])
        np.testing.assert_allclose(r1, r0 + 7.5 * mi / 60.0, rtol=1e-6, atol=1e-6)
        assert mi.max() >= 0
    assert lag.episodes == 2 and lag.lam == 7.5  # no update yet


def test_dual_update_follows_the_projected_ascent_rule():
    _, lag = _pair(lambda_init=1.0, lr=4.0, update_episodes=2, margin=0.05)
    lag.reset()
    rng = np.random.default_rng(1)
    finished = []
    for _ in range(SC.num_slots):
        a = rng.uniform(-1, 1, size=(2, 2 * SC.num_uavs + 1)).astype(np.float32)
        _, _, done, infos = lag.step(a)
        finished += [infos[i]["mi_bits"] for i in np.flatnonzero(done)]
    assert len(finished) == 2 and len(lag.history) == 1
    gap = (60.0 * 1.05 - np.mean(finished)) / 60.0
    assert lag.lam == pytest.approx(max(0.0, 1.0 + 4.0 * gap), rel=1e-12)
    assert lag.history[0]["mean_gap"] == pytest.approx(gap, rel=1e-12)


def test_lambda_stays_in_its_bounds():
    _, lag = _pair(lambda_init=0.5, lr=1000.0, update_episodes=1, lambda_max=3.0)
    lag._pending = [0.0]  # all of the budget missed
    lag._dual_update()
    assert lag.lam == 3.0
    lag._pending = [1e6]  # far above it
    lag._dual_update()
    assert lag.lam == 0.0


@pytest.mark.parametrize(
    ("kw", "match"),
    [({"lr": -1.0}, "lr"), ({"update_episodes": 0}, "update_episodes"), ({"margin": float("nan")}, "margin"),
     ({"lambda_init": 10.0, "lambda_max": 1.0}, "lambda_init")],
)  # fmt: skip
def test_config_is_checked(kw, match):
    with pytest.raises(InputError, match=match):
        LagrangianConfig(**kw)


def test_config_from_dict_rejects_unknown_keys():
    with pytest.raises(InputError, match="lagrangian.bogus"):
        LagrangianConfig.from_dict({"bogus": 1})
    assert LagrangianConfig.from_dict({"lr": 2.0}).lr == 2.0


def test_zero_budget_is_refused():
    env = coisac_env.make_vec(1, scenario=SC, power="uniform")
    with pytest.raises(InputError, match="mi_min_bits"):
        LagrangianVecEnv(env, 0.0)
