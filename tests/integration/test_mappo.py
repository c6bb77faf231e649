"""MAPPO: the actor ignores the global state, the critic reads only it, training improves the
return; IPPO keeps the old parameter-shared PPO; old "mappo" run folders load as IPPO."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from train_setup import SMALL, TINY, small

from agents.mappo import CentralStateVecEnv, MAPPOPolicy, actor_dim, make_mappo, make_mappo_vec_env
from coisac_env.errors import InputError
from coisac_env.parallel_env import CoISACParallelEnv
from coisac_env.vec import SharedUAVVecEnv


@pytest.fixture(scope="module")
def model():
    sc = small()
    env = make_mappo_vec_env(sc, 2, seed=0)
    m = make_mappo(env, sc, seed=0, n_steps=16, batch_size=32, n_epochs=1)
    m.learn(96)  # weights away from their initialisation
    return m, sc


def _inputs(sc, n=6, seed=0):
    env = CentralStateVecEnv(2, scenario=sc, randomize=True)
    env.seed(seed)
    obs = env.reset()
    rng = np.random.default_rng(seed)
    for _ in range(3):
        obs, *_ = env.step(rng.uniform(-1, 1, (env.num_envs, 3)).astype(np.float32))
    return torch.as_tensor(obs[:n])


def test_inputs_are_local_id_then_the_parallel_envs_state():
    sc = small()
    mine = CentralStateVecEnv(2, scenario=sc, randomize=True)
    ref = SharedUAVVecEnv(2, scenario=sc, randomize=True)
    mine.seed(4)
    ref.seed(4)
    a, b = mine.reset(), ref.reset()
    rng = np.random.default_rng(0)
    k, d = sc.num_uavs, actor_dim(sc)
    for _ in range(sc.num_slots + 2):  # across an auto-reset
        np.testing.assert_array_equal(a[:, :d], b)
        states = mine.layout.build(mine.sim)
        for slot in range(mine.num_envs):
            np.testing.assert_array_equal(a[slot, d:], states[slot // k])
        act = rng.uniform(-1, 1, (mine.num_envs, 3)).astype(np.float32)
        a, _, _, infos_a = mine.step(act)
        b, _, _, _ = ref.step(act)
        for i in np.flatnonzero([("terminal_observation" in info) for info in infos_a]):
            assert infos_a[i]["terminal_observation"].shape == (mine.observation_space.shape[0],)
    assert mine.observation_space.contains(a[0])
    # the state columns are what the PettingZoo env's state() gives for the same mission
    par = CoISACParallelEnv(scenario=sc)
    par.reset(seed=0)
    vec = CentralStateVecEnv(1, scenario=sc)
    obs = vec.reset()
    np.testing.assert_array_equal(obs[0, d:], par.state())
    assert par.state_space.contains(par.state())


def test_actor_ignores_the_state_and_the_critic_reads_only_it(model):
    m, sc = model
    policy = m.policy
    d = actor_dim(sc)
    x = _inputs(sc)
    rng = np.random.default_rng(1)
    other_state = x.clone()
    other_state[:, d:] = torch.as_tensor(rng.uniform(-1, 1, (len(x), x.shape[1] - d)), dtype=torch.float32)
    other_local = x.clone()
    other_local[:, : d - sc.num_uavs] += 0.3
    with torch.no_grad():
        mean = policy.get_distribution(x).distribution.mean
        value = policy.predict_values(x)
        assert torch.equal(policy.get_distribution(other_state).distribution.mean, mean)
        assert not torch.allclose(policy.predict_values(other_state), value)
        assert torch.equal(policy.predict_values(other_local), value)
        assert not torch.allclose(policy.get_distribution(other_local).distribution.mean, mean)
    # gradients: d(mean)/d(state) and d(value)/d(local) are exactly zero, the others are not
    x = x.clone().requires_grad_(True)
    policy.get_distribution(x).distribution.mean.sum().backward()
    assert torch.count_nonzero(x.grad[:, d:]) == 0 and torch.count_nonzero(x.grad[:, :d]) > 0
    x.grad = None
    policy.predict_values(x).sum().backward()
    assert torch.count_nonzero(x.grad[:, :d]) == 0 and torch.count_nonzero(x.grad[:, d:]) > 0


def test_execution_is_decentralized(model):
    m, sc = model
    env = CoISACParallelEnv(scenario=sc)
    obs, _ = env.reset(seed=3)
    uavs = [a for a in env.possible_agents if a.startswith("uav_")]
    policy = MAPPOPolicy(m)
    a = policy.actions(obs, uavs, state=env.state())
    b = policy.actions(obs, uavs, state=np.zeros_like(env.state()))
    for agent in a:
        np.testing.assert_array_equal(a[agent], b[agent])


def _return(m, sc, seed=0):
    env = CoISACParallelEnv(scenario=sc, mi_shield=True)
    obs, _ = env.reset(seed=seed)
    uavs = [a for a in env.possible_agents if a.startswith("uav_")]
    policy, total = MAPPOPolicy(m), 0.0
    while env.agents:
        obs, rewards, *_ = env.step(policy.actions(obs, uavs, state=env.state()))
        total += rewards[uavs[0]]
    return total


def test_a_short_run_improves_the_return():
    torch.set_num_threads(1)
    sc = small()
    env = make_mappo_vec_env(sc, 4, seed=0, mi_shield=True)
    m = make_mappo(env, sc, seed=0, n_steps=32, batch_size=128, n_epochs=5, learning_rate=1e-3)
    before = _return(m, sc)
    m.learn(1024 * sc.num_uavs)  # 1024 env steps
    after = _return(m, sc)
    # measured 3.55 -> 6.29 (sum rate 106 -> 189) with this seed
    assert after > before + 1.0


def test_old_mappo_run_folders_load_as_ippo(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("COISAC_NO_PROGRESS", "1")
    from agents.registry import load_learned
    from agents.rollout import run_episode
    from coisac_env.cli import main as coisac
    from train.main import main

    out = tmp_path / "old"
    main([*SMALL, *TINY, "--algo", "ippo", "--timesteps", "128", "--eval-every", "0", "--checkpoint-every", "0",
          "--out", str(out)])  # fmt: skip
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["critic"] == "local"
    new = run_episode(load_learned("ippo", out / "model.zip"), small(), episode=5)[0]
    # what a run folder of the earlier naming holds: "algo": "mappo", no "critic"
    cfg["algo"] = "mappo"
    del cfg["critic"]
    (out / "config.json").write_text(json.dumps(cfg))
    policy = load_learned("mappo", out / "model.zip")
    assert type(policy).__name__ == "SharedPolicy" and policy.learned.algo == "ippo"
    old = run_episode(policy, small(), episode=5)[0]
    np.testing.assert_array_equal(old.trajectory, new.trajectory)
    # it cannot be resumed (its steps were agent steps): a one-line error
    argv = ["train", *SMALL, *TINY, "--algo", "ippo", "--timesteps", "256", "--out", str(out), "--resume"]
    assert coisac(argv) == 2
    err = capsys.readouterr().err
    assert "old 'mappo'" in err and len(err.strip().splitlines()) == 1


def test_mappo_resume_continues(tmp_path, monkeypatch):
    monkeypatch.setenv("COISAC_NO_PROGRESS", "1")
    from train.main import main

    out = tmp_path / "m"
    argv = [*SMALL, *TINY, "--algo", "mappo", "--eval-every", "0", "--checkpoint-every", "128", "--out", str(out)]
    main([*argv, "--timesteps", "128"])
    result = main([*argv, "--timesteps", "256", "--resume"])
    assert result["timesteps"] == 256
    assert sorted(p.name for p in (out / "checkpoints").iterdir()) == ["model_128.zip", "model_256.zip"]


def test_split_extractor_checks_its_sizes():
    from agents.mappo import SplitMlpExtractor

    with pytest.raises(InputError, match="actor_dim"):
        SplitMlpExtractor(10, 10, [8], torch.nn.Tanh)


def test_learning_curves_convert_only_old_mappo_runs_to_env_steps(tmp_path):
    from train.curves import _agents_per_step

    sc = small().to_dict()
    cases = {
        "old": ({"algo": "mappo", "scenario": sc}, 3),
        "new": ({"algo": "mappo", "critic": "state", "scenario": sc}, 1),
        "ippo": ({"algo": "ippo", "critic": "local", "scenario": sc}, 1),
        "ppo": ({"algo": "ppo", "scenario": sc}, 1),
    }
    for name, (cfg, k) in cases.items():
        (tmp_path / name).mkdir()
        (tmp_path / name / "config.json").write_text(json.dumps(cfg))
        assert _agents_per_step(tmp_path / name / "progress.csv") == k, name
