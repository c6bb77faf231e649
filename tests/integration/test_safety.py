"""Bad actions and env options (issue 10): a clear InputError before anything changes.

Each bad action is tried in the middle of an episode; the episode then goes on, and its
observations, rewards and plan are compared with a run that never saw the bad call.
"""

from __future__ import annotations

import numpy as np
import pytest

import coisac_env
from coisac_env.errors import InputError
from coisac_env.gym_env import CoISACEnv
from coisac_env.parallel_env import CoISACParallelEnv
from coisac_env.scenario import get_scenario
from coisac_env.vec import SharedUAVVecEnv


def small():
    return get_scenario("paper-1", **{"num_slots": 8, "mi_min_bits": 6.0, "codebook.q": 3, "codebook.l": 4})


K = 3  # paper-1's UAVs
A = 2 * K + 1


def _nan_at(i: int, shape=(A,), value=np.nan) -> np.ndarray:
    a = np.zeros(shape, dtype=np.float32)
    a.flat[i] = value
    return a


# --- CoISAC-v0 ---------------------------------------------------------------------------------

BAD_GYM_ACTIONS = {
    "nan delta": (np.r_[np.zeros(2 * K), np.nan], r"action\[6\]: must be finite, got nan"),
    "inf velocity": (np.r_[0.0, np.inf, np.zeros(2 * K - 1)], r"action\[1\]: must be finite, got inf"),
    "-inf": (np.r_[np.zeros(4), -np.inf, 0.0, 0.0], r"action\[4\]: must be finite, got -inf"),
    "complex": (np.zeros(A, dtype=complex), "expected real numbers, got dtype complex128"),
    "strings": (np.array(["0.5"] * A), "expected real numbers, got dtype <U3"),
    "string": ("0.5", "expected real numbers"),
    "objects": (np.array([0.1] * (A - 1) + [None], dtype=object), "got dtype object"),
    "bools": (np.ones(A, dtype=bool), "got dtype bool"),
    "too long": (np.zeros(A + 1), rf"expected shape \({A},\), got shape \({A + 1},\)"),
    "batched": (np.zeros((1, A)), rf"expected shape \({A},\), got shape \(1, {A}\)"),
    "ragged": ([[0.0, 0.0], [0.0]], "action: expected an array"),
}


def _gym_run(env, actions, bad=None, at=3):
    """Rewards, observations and the episode plan of ``actions``, with every ``bad`` action tried at step ``at``."""
    obs, _ = env.reset(seed=5)
    trace = [obs]
    for n, a in enumerate(actions):
        if n == at and bad is not None:
            for action, pattern in bad:
                with pytest.raises(InputError, match=pattern):
                    env.step(action)
        obs, r, term, _, info = env.step(a)
        trace += [obs, np.array([r, info["mi_bits"], info["episode_sum_rate"]])]
        if term:
            break
    return np.concatenate([np.ravel(t) for t in trace]), env.episode_plan()


def test_bad_gym_actions_raise_and_the_episode_goes_on():
    sc = small()
    acts = np.random.default_rng(0).uniform(-1, 1, size=(sc.num_slots, A)).astype(np.float32)
    ref, ref_plan = _gym_run(CoISACEnv(scenario=sc, mi_shield=True), acts)
    got, plan = _gym_run(CoISACEnv(scenario=sc, mi_shield=True), acts, bad=list(BAD_GYM_ACTIONS.values()))
    np.testing.assert_array_equal(got, ref)
    np.testing.assert_array_equal(plan.trajectory, ref_plan.trajectory)
    np.testing.assert_array_equal(plan.delta, ref_plan.delta)
    assert np.isfinite(plan.evaluate().sum_rate)


def test_nan_delta_of_the_issue_is_refused():
    env = CoISACEnv(scenario=small())
    env.reset(seed=0)
    with pytest.raises(InputError, match=r"action\[6\]: must be finite, got nan"):
        env.step(np.r_[np.zeros(6), np.nan])
    obs, r, *_ = env.step(np.zeros(A))
    assert np.isfinite(obs).all() and np.isfinite(r)
    assert int(env.sim.slot[0]) == 1  # the refused call did not count as a step


def test_integer_actions_are_real_numbers():
    sc = small()
    a, b = CoISACEnv(scenario=sc), CoISACEnv(scenario=sc)
    a.reset(seed=1)
    b.reset(seed=1)
    act = np.array([1, 0, 0, -1, 1, 1, 0])
    np.testing.assert_array_equal(a.step(act)[0], b.step(act.astype(np.float32))[0])


# --- PettingZoo ----------------------------------------------------------------------------------


def _dict(a: np.ndarray) -> dict[str, np.ndarray]:
    return {f"uav_{i}": a[2 * i : 2 * i + 2] for i in range(K)} | {"scheduler": a[2 * K :]}


def _bad_dicts(good: dict[str, np.ndarray]):
    def edit(**changes):
        d = dict(good)
        for key, value in changes.items():
            if value is None:
                d.pop(key)
            else:
                d[key] = value
        return d

    return [
        (edit(scheduler=None), "no action for agent 'scheduler'"),
        (edit(uav_1=None), "no action for agent 'uav_1'"),
        ({**good, "uav_9": np.zeros(2)}, "unknown agent 'uav_9'"),
        (edit(uav_2=np.zeros(3)), r"actions\['uav_2'\]: expected shape \(2,\), got shape \(3,\)"),
        (edit(scheduler=np.float32(0.0)), r"actions\['scheduler'\]: expected shape \(1,\), got shape \(\)"),
        (edit(uav_0=np.array(["a", "b"])), r"actions\['uav_0'\]: expected real numbers"),
        (edit(uav_1=np.array([np.nan, 0.0])), r"actions\['uav_1'\]\[0\]: must be finite, got nan"),
        (edit(scheduler=np.array([np.inf])), r"actions\['scheduler'\]\[0\]: must be finite, got inf"),
        (edit(uav_0=np.array([0.1j, 0.0])), "expected real numbers, got dtype complex128"),
        ([good], "expected a dict"),
    ]


def _par_run(env, actions, bad_at=None):
    obs, _ = env.reset(seed=2)
    trace = [obs["scheduler"]]
    for n, a in enumerate(actions):
        if not env.agents:
            break
        if n == bad_at:
            for d, pattern in _bad_dicts(_dict(a)):
                with pytest.raises(InputError, match=pattern):
                    env.step(d)
        obs, rew, *_ = env.step(_dict(a))
        trace += [obs["scheduler"], obs["uav_1"], np.array([rew["uav_0"]])]
    return np.concatenate(trace), env.episode_plan()


def test_bad_parallel_actions_raise_name_the_agent_and_the_episode_goes_on():
    sc = small()
    acts = np.random.default_rng(1).uniform(-1, 1, size=(sc.num_slots, A)).astype(np.float32)
    ref, ref_plan = _par_run(CoISACParallelEnv(scenario=sc), acts)
    got, plan = _par_run(CoISACParallelEnv(scenario=sc), acts, bad_at=4)
    np.testing.assert_array_equal(got, ref)
    np.testing.assert_array_equal(plan.delta, ref_plan.delta)
    env = CoISACParallelEnv(scenario=sc)
    env.reset(seed=0)
    while env.agents:
        env.step(_dict(np.zeros(A)))
    with pytest.raises(InputError, match="episode is over"):
        env.step(_dict(np.zeros(A)))


# --- VecEnvs -------------------------------------------------------------------------------------


def _vec_run(vec, actions, bad=None, at=2):
    vec.seed(3)
    trace = [vec.reset()]
    for t, a in enumerate(actions):
        if t == at and bad is not None:
            for action, pattern in bad:
                with pytest.raises(InputError, match=pattern):
                    vec.step(action)
        obs, rew, done, infos = vec.step(a)
        trace += [obs.ravel(), rew, done.astype(float)]
    return np.concatenate([np.ravel(t) for t in trace])


def test_make_vec_refuses_bad_actions_without_reshaping():
    n, sc = 3, small()
    acts = np.random.default_rng(2).uniform(-1, 1, size=(sc.num_slots + 2, n, A)).astype(np.float32)
    bad = [
        (np.zeros(n * A), rf"expected shape \({n}, {A}\), got shape \({n * A},\)"),  # same total size
        (np.zeros((A, n)), rf"expected shape \({n}, {A}\), got shape \({A}, {n}\)"),
        (np.zeros((n, A), dtype=complex), "expected real numbers"),
        (np.full((n, A), "1"), "expected real numbers"),
        (_nan_at(A + 6, (n, A)), "actions: env 1, entry 6: must be finite, got nan"),
        (_nan_at(2 * A, (n, A), np.inf), "actions: env 2, entry 0: must be finite, got inf"),
    ]
    ref = _vec_run(coisac_env.make_vec(n, scenario=sc, mi_shield=True), acts)
    got = _vec_run(coisac_env.make_vec(n, scenario=sc, mi_shield=True), acts, bad=bad)
    np.testing.assert_array_equal(got, ref)  # crosses an auto-reset too


def test_shared_uav_vec_env_names_game_and_uav():
    g, sc = 2, small()
    acts = np.random.default_rng(3).uniform(-1, 1, size=(sc.num_slots, g * K, 3)).astype(np.float32)
    bad = [
        (np.zeros((g * K * 3,)), rf"expected shape \({g * K}, 3\)"),
        (np.zeros((g, K, 3)), rf"expected shape \({g * K}, 3\), got shape \({g}, {K}, 3\)"),
        (_nan_at(4 * 3 + 2, (g * K, 3)), r"actions: env 4 \(game 1, uav_1\), entry 2: must be finite, got nan"),
    ]
    ref = _vec_run(SharedUAVVecEnv(g, scenario=sc), acts)
    got = _vec_run(SharedUAVVecEnv(g, scenario=sc), acts, bad=bad)
    np.testing.assert_array_equal(got, ref)


def test_shared_uav_vec_env_scheduler_checks():
    sc = small()
    with pytest.raises(InputError, match="scheduler: .* got 1.5"):
        SharedUAVVecEnv(1, scheduler=1.5, scenario=sc)
    vec = SharedUAVVecEnv(1, scheduler=lambda obs: np.full(len(obs), np.nan), scenario=sc)
    vec.reset()
    with pytest.raises(InputError, match="scheduler's delta: must be finite"):
        vec.step(np.zeros((K, 2), dtype=np.float32))
    assert int(vec.sim.slot[0]) == 0


# --- env options ---------------------------------------------------------------------------------

BAD_OPTIONS = [
    ({"mi_min_bits": float("nan")}, "mi_min_bits: .*got nan"),
    ({"mi_min_bits": float("inf")}, "mi_min_bits: .*got inf"),
    ({"mi_min_bits": -1.0}, "mi_min_bits: .*got -1.0"),
    ({"mi_min_bits": "5"}, "mi_min_bits: .*got '5'"),
    ({"rate_scale": float("nan")}, "rate_scale: .*got nan"),
    ({"mi_penalty": float("inf")}, "mi_penalty: .*got inf"),
    ({"separation_penalty": True}, "separation_penalty: .*got True"),
    ({"mi_penalty": 10**400}, "mi_penalty: expected a finite number"),
    ({"power": "foo"}, "power: expected one of optimized, uniform, got 'foo'"),
    ({"replay_mode": 1}, "replay_mode: .*got 1"),
    ({"mi_shield": "yes"}, "mi_shield: expected true or false, got 'yes'"),
    ({"randomize": 1}, "randomize: .*got 1"),
    ({"bogus": 1}, "env option 'bogus'=1: unknown"),
]
FACTORIES = {
    "gym": lambda sc, kw: CoISACEnv(scenario=sc, **kw),
    "parallel": lambda sc, kw: CoISACParallelEnv(scenario=sc, **kw),
    "vec": lambda sc, kw: coisac_env.make_vec(2, scenario=sc, **kw),
    "shared": lambda sc, kw: SharedUAVVecEnv(1, scenario=sc, **kw),
}


@pytest.mark.parametrize("view", FACTORIES)
@pytest.mark.parametrize(("options", "pattern"), BAD_OPTIONS, ids=[str(o) for o, _ in BAD_OPTIONS])
def test_bad_env_options_raise_at_construction(view, options, pattern):
    with pytest.raises(InputError, match=pattern):
        FACTORIES[view](small(), options)


def test_good_env_options_still_build():
    env = CoISACEnv(scenario=small(), mi_min_bits=0, rate_scale=None, mi_penalty=0, power="uniform", mi_shield=False)
    assert env.sim.mi_min_bits == 0.0 and env.mi_penalty == 0.0
