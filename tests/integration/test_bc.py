"""Behaviour cloning: the pairs are the plan's moves, the cloned policy flies the plan, and
``coisac train --pretrain`` records it and refuses bad plan files."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
import torch
from train_setup import SMALL, TINY, small

import coisac_env
from agents.bc import NOISY_REPLAYS, demonstrations, pretrain, read_plans
from agents.heuristics import GreedyPolicy
from agents.ppo import SB3Policy, make_ppo
from agents.rollout import run_episode
from coisac_env.cli import main as coisac
from coisac_env.errors import InputError
from coisac_env.plan import write_plan
from coisac_env.scenario import get_scenario


@pytest.fixture(scope="module")
def plan():
    return GreedyPolicy().plan(small())


@pytest.mark.parametrize("algo", ["ppo", "ippo", "mappo"])
def test_pairs_are_the_plans_moves(plan, algo):
    sc = plan.scenario
    k, n = sc.num_uavs, sc.num_slots
    demo = demonstrations([plan], algo, {"mi_shield": True}, gamma=1.0)
    moves = np.diff(np.asarray(plan.trajectory), axis=0) / sc.max_step_m  # (N-1, K, 2), independent of the env
    vote = 2.0 * np.asarray(plan.delta) - 1.0
    assert demo.max_deviation_m[0] < 1e-4  # the replay flew the plan
    if algo == "ppo":
        assert demo.obs.shape == (n, 6 * k + 2 * 3 + 3) and demo.actions.shape == (n, 2 * k + 1)
        np.testing.assert_allclose(demo.actions[:-1, : 2 * k], moves.reshape(n - 1, 2 * k), atol=1e-6)
        np.testing.assert_allclose(demo.actions[-1, : 2 * k], 0.0)
        np.testing.assert_allclose(demo.actions[:, -1], vote, atol=1e-6)
    else:
        width = 3 * k + 2 * 3 + 7 + (6 * k + 2 * 3 + 3 if algo == "mappo" else 0)
        assert demo.obs.shape == (n * k, width) and demo.actions.shape == (n * k, 3)
        acts = demo.actions.reshape(n, k, 3)
        np.testing.assert_allclose(acts[:-1, :, :2], moves, atol=1e-6)
        np.testing.assert_allclose(acts[:, :, 2], np.repeat(vote[:, None], k, axis=1), atol=1e-6)
        np.testing.assert_array_equal(demo.obs.reshape(n, k, -1)[:, :, 2 * k + 2 * 3 + 7 : 3 * k + 2 * 3 + 7],
                                      np.broadcast_to(np.eye(k), (n, k, k)))  # fmt: skip
    # undiscounted return from slot 0: the rate reward of the replayed mission (no penalty is due)
    assert demo.returns[0] == pytest.approx(demo.replayed_sum_rate[0] / (10 * k), rel=1e-9)
    assert demo.plan_sum_rate[0] == pytest.approx(plan.evaluate().sum_rate, rel=1e-12)


def test_noisy_replays_label_the_way_back_to_the_plan(plan):
    """DART: the noisy replays leave the plan, and each visited state's label is the move from
    the UAVs' actual positions (read back from the observation) toward the plan's next point."""
    from coisac_env.gym_env import ObservationLayout

    sc = plan.scenario
    k, n = sc.num_uavs, sc.num_slots
    demo = demonstrations([plan], "ppo", {"mi_shield": True}, noisy_replays=3, noise=0.3, seed=1)
    assert demo.obs.shape == (4 * n, 27)
    layout = ObservationLayout(sc)
    pos = demo.obs[:, : 2 * k].reshape(-1, k, 2).astype(float) * layout.scale + layout.centre
    slot = np.tile(np.arange(n), 4)
    traj = np.asarray(plan.trajectory)
    off = np.linalg.norm(pos - traj[slot], axis=-1).max(axis=-1)
    assert off[:n].max() < 1e-3 and off[n:].max() > 5.0  # the clean replay is on the plan, the noisy ones not
    for i in np.flatnonzero(slot < n - 1):
        want = (traj[slot[i] + 1] - pos[i]) / sc.max_step_m
        want /= np.maximum(np.linalg.norm(want, axis=-1, keepdims=True), 1.0)
        np.testing.assert_allclose(demo.actions[i, : 2 * k], want.ravel(), atol=1e-4)
    np.testing.assert_allclose(demo.actions[:, -1], np.tile(2 * np.asarray(plan.delta) - 1, 4), atol=1e-6)
    again = demonstrations([plan], "ppo", {"mi_shield": True}, noisy_replays=3, noise=0.3, seed=1)
    np.testing.assert_array_equal(again.obs, demo.obs)  # seeded
    with pytest.raises(InputError, match="noise"):
        demonstrations([plan], "ppo", noisy_replays=1, noise=2.0)


def test_the_cloned_policy_flies_the_plan(plan):
    torch.manual_seed(0)
    sc = plan.scenario
    demo = demonstrations([plan], "ppo", {"mi_shield": True})
    model = make_ppo(coisac_env.make_vec(2, scenario=sc, mi_shield=True), seed=0)
    policy = SB3Policy(model)
    policy.env_kwargs = {"mi_shield": True}
    untrained, _ = run_episode(policy, sc)
    stats = pretrain(model.policy, demo, epochs=300, seed=0)
    assert stats["pairs"] == sc.num_slots and stats["action_mse_after"] < 0.01 * stats["action_mse_before"]
    assert stats["value_mse_after"] < 0.01 * stats["value_mse_before"]
    cloned, _ = run_episode(policy, sc)
    # measured: 7 m at most from the plan, sum rate 246.9 (replay 242.1, plan 255.0, untrained 106)
    assert np.abs(cloned.trajectory - plan.trajectory).max() < 20.0
    assert np.abs(untrained.trajectory - plan.trajectory).max() > 100.0
    assert cloned.evaluate().sum_rate == pytest.approx(demo.replayed_sum_rate[0], rel=0.05)


def test_read_plans_checks_sizes(plan, tmp_path):
    path = write_plan(tmp_path / "p.json", plan)
    assert read_plans([str(path)], small())[0].scenario == plan.scenario
    other = get_scenario("paper-1", **{"num_slots": 8, "start_m": [[0, 0], [0, 150]], "end_m": [[500, 0], [500, 200]],
                                        "altitude_m": [80, 80]})  # fmt: skip
    with pytest.raises(InputError, match="K=3, M=3; the run's scenario has K=2"):
        read_plans([str(path)], other)
    with pytest.raises(InputError, match="at least one"):
        read_plans([], small())


def test_train_pretrain_records_and_starts_from_the_clone(plan, tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("COISAC_NO_PROGRESS", "1")
    from train.main import main

    path = write_plan(tmp_path / "plan.json", plan)
    out = tmp_path / "bc"
    result = main([*SMALL, *TINY, "--timesteps", "128", "--eval-every", "0", "--checkpoint-every", "0",
                   "--pretrain", str(path), "--out", str(out)])  # fmt: skip
    bc = json.loads((out / "bc.json").read_text())
    pairs = 8 * (1 + NOISY_REPLAYS)  # the clean replay + the default noisy ones, 8 slots each
    assert bc["pairs"] == pairs and bc["plans"] == [str(path)] and result["bc"]["pairs"] == pairs
    assert json.loads((out / "config.json").read_text())["pretrain"] == [str(path)]
    with open(out / "progress.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert [int(r["timesteps"]) for r in rows] == [0, 128]
    assert float(rows[0]["sum_rate"]) == pytest.approx(bc["replayed_sum_rate"][0], rel=0.05)
    assert f"pretrained on 1 plan(s), {pairs} pairs" in capsys.readouterr().out


def test_train_pretrain_refuses_bad_plans(tmp_path, capsys):
    bad = tmp_path / "bad.json"
    bad.write_bytes(b"\x80\x04K\x01.")  # a pickle, not a plan
    for args in (["--pretrain", str(bad)], ["--pretrain", str(tmp_path / "missing.json")]):
        assert coisac(["train", *SMALL, *TINY, "--timesteps", "64", "--out", str(tmp_path / "r"), *args]) == 2
        err = capsys.readouterr().err
        assert err.startswith("coisac: error:") and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "r").exists()  # refused before anything was written


def test_fine_tuning_explores_at_the_dart_noise_under_the_runs_own_hp():
    """With --pretrain the PPO std starts at the DART noise and the learning rate at 1e-4, unless --hp says
    otherwise (key by key inside policy_kwargs); without --pretrain PPO's own defaults stay."""
    from agents.ppo import PPO_HYPERPARAMETERS
    from train.main import TrainConfig

    sc = small().to_dict()
    tuned = TrainConfig(scenario=sc, pretrain=["plan.json"]).hyperparameters
    assert np.exp(tuned["policy_kwargs"]["log_std_init"]) == pytest.approx(0.05, rel=1e-3)  # the default noise
    assert tuned["learning_rate"] == 1e-4 and tuned["n_epochs"] == PPO_HYPERPARAMETERS["n_epochs"]
    mine = {"learning_rate": 3e-4, "policy_kwargs": {"net_arch": [64]}}
    own = TrainConfig(scenario=sc, pretrain=["plan.json"], hyperparameters=mine).hyperparameters
    assert own["learning_rate"] == 3e-4 and own["policy_kwargs"]["net_arch"] == [64]
    assert own["policy_kwargs"]["log_std_init"] == tuned["policy_kwargs"]["log_std_init"]
    again = TrainConfig(scenario=sc, pretrain=["plan.json"], hyperparameters=tuned).hyperparameters
    assert again == tuned  # a saved config.json resolves to itself (--resume compares them)
    plain = TrainConfig(scenario=sc).hyperparameters
    assert plain["learning_rate"] == PPO_HYPERPARAMETERS["learning_rate"]
    assert plain["policy_kwargs"]["log_std_init"] == PPO_HYPERPARAMETERS["policy_kwargs"]["log_std_init"]
