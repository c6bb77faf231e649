"""`coisac train` in-process on tiny budgets: the run folder's files, resume, and the rollouts."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
from train_setup import SMALL, TINY, small

from agents.heuristics import GreedyPolicy
from agents.ppo import SB3Policy, load_ppo
from agents.rollout import replay_plan, run_episode
from coisac_env.cli import main as coisac


@pytest.fixture(scope="module")
def run(tmp_path_factory, monkeypatch_module):
    out = tmp_path_factory.mktemp("runs") / "ppo"
    monkeypatch_module.setenv("COISAC_NO_PROGRESS", "1")
    from train.main import main

    result = main([*SMALL, *TINY, "--timesteps", "256", "--eval-every", "128", "--checkpoint-every", "128",
                   "--env-opt", "mi_shield=true", "--seed", "3", "--out", str(out)])  # fmt: skip
    return out, result


@pytest.fixture(scope="module")
def monkeypatch_module():
    mp = pytest.MonkeyPatch()
    yield mp
    mp.undo()


def test_run_folder(run):
    out, result = run
    for name in ("config.json", "model.zip", "progress.csv", "learning_curve.png", "eval_plan.json", "state.json"):
        assert (out / name).is_file(), name
    import torch

    env = json.loads((out / "environment.json").read_text())  # what the run was made with
    assert env["packages"]["torch"] == torch.__version__ and env["python"].startswith("3.")
    assert sorted(p.name for p in (out / "checkpoints").iterdir()) == ["model_128.zip", "model_256.zip"]
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["algo"] == "ppo" and cfg["timesteps"] == 256 and cfg["seed"] == 3
    assert cfg["scenario"]["num_slots"] == 8 and cfg["scenario"]["mi_min_bits"] == 6.0
    assert cfg["hyperparameters"]["n_steps"] == 64 and cfg["hyperparameters"]["gamma"] == 0.995
    assert cfg["env_kwargs"] == {"mi_shield": True}
    with open(out / "progress.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert [int(r["timesteps"]) for r in rows] == [128, 256]  # the last row is the final model's, once
    assert result["timesteps"] == 256


def test_progress_rows_are_the_evaluator_on_the_model(run):
    out, _ = run
    model = load_ppo(out / "model.zip")
    policy = SB3Policy(model)
    policy.env_kwargs = {"mi_shield": True}
    plan, seconds = run_episode(policy, small(), episode=10_003)
    with open(out / "progress.csv") as fh:
        last = list(csv.DictReader(fh))[-1]
    assert float(last["sum_rate"]) == pytest.approx(plan.evaluate().sum_rate, rel=1e-9)
    assert seconds > 0


def test_resume_continues_to_the_new_total(run, capsys):
    out, _ = run
    first = (out / "environment.json").read_text()
    (out / "environment.json").write_text(first.replace('"python"', '"python_first"'))  # marks the first run's
    assert coisac(["train", *SMALL, *TINY, "--timesteps", "384", "--eval-every", "0", "--checkpoint-every", "0",
                   "--env-opt", "mi_shield=true", "--seed", "3", "--out", str(out), "--resume"]) == 0  # fmt: skip
    assert json.loads((out / "state.json").read_text())["timesteps"] == 384
    assert "trained 384 steps" in capsys.readouterr().out
    assert "python_first" in (out / "environment.json").read_text()  # the first run's environment kept
    assert json.loads((out / "environment-resumed.json").read_text())["packages"]["numpy"]


def test_resume_refuses_another_config(run, capsys):
    out, _ = run
    status = coisac(["train", *SMALL, *TINY, "--timesteps", "512", "--hp", "gamma=0.9", "--out", str(out), "--resume"])
    assert status == 2
    assert "hyperparameters differs" in capsys.readouterr().err


def test_bad_hyperparameter_is_one_line_error(tmp_path, capsys):
    assert coisac(["train", *SMALL, "--hp", "gama=0.9", "--out", str(tmp_path / "x")]) == 2
    assert "unknown PPO hyperparameter 'gama'" in capsys.readouterr().err


def test_bad_randomize_field_is_one_line_error(tmp_path, capsys):
    bad = 'randomize={"bs": true, "bs_jitter": 80}'
    assert coisac(["train", *SMALL, "--env-opt", bad, "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert "randomize.bs_jitter: unknown" in err and "Traceback" not in err


def test_replay_reproduces_a_plan_policy():
    sc = small()
    plan = GreedyPolicy().plan(sc)
    again = replay_plan(plan)
    np.testing.assert_allclose(again.trajectory, plan.trajectory)
    assert again.evaluate().sum_rate == pytest.approx(plan.evaluate().sum_rate, rel=1e-12)
    ep, _ = run_episode(GreedyPolicy(), sc)
    assert ep.scheme == "greedy" and ep.evaluate().sum_rate == pytest.approx(plan.evaluate().sum_rate, rel=1e-12)


@pytest.mark.parametrize(("algo", "policy_class"), [("ippo", "SharedPolicy"), ("mappo", "MAPPOPolicy")])
def test_multi_agent_trains_and_its_episode_is_the_parallel_envs(tmp_path, monkeypatch, algo, policy_class):
    monkeypatch.setenv("COISAC_NO_PROGRESS", "1")
    from agents.registry import load_learned
    from train.main import main

    out = tmp_path / algo
    result = main([*SMALL, *TINY, "--algo", algo, "--timesteps", "192", "--eval-every", "0",
                   "--checkpoint-every", "0", "--out", str(out)])  # fmt: skip
    # env steps: 2 games x 64 steps per rollout = 128 env steps (384 agent samples), so 2 rollouts
    assert result["timesteps"] == 256 and (out / "model.zip").is_file()
    assert json.loads((out / "state.json").read_text())["timesteps"] == 256
    policy = load_learned(algo, out / "model.zip")
    assert type(policy).__name__ == policy_class
    plan, _ = run_episode(policy, small(), episode=10_000)
    with open(out / "progress.csv") as fh:
        last = list(csv.DictReader(fh))[-1]
    assert float(last["sum_rate"]) == pytest.approx(plan.evaluate().sum_rate, rel=1e-9)
    assert float(last["radar_mi"]) == pytest.approx(plan.evaluate().radar_mi, rel=1e-9)


def test_demo_runs_end_to_end_on_a_tiny_budget(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("COISAC_NO_PROGRESS", "1")
    from eval.main import demo_main

    out, run_dir = tmp_path / "demo", tmp_path / "run"
    argv = [*SMALL, "--timesteps", "128", "--n-envs", "2", "--aosca-opt", "max_iter=1",
            "--cache", str(tmp_path / "cache"), "--out", str(out), "--run", str(run_dir)]  # fmt: skip
    summary, rows = demo_main(argv)
    text = capsys.readouterr().out
    assert [r["policy"] for r in summary] == ["ppo", "aosca", "ascent", "greedy", "straight"]
    assert "/aosca" in text and (out / "compare_paper-1.png").is_file() and (out / "aosca.json").is_file()
    assert (run_dir / "model.zip").is_file() and (run_dir / "learning_curve.png").is_file()
    with open(run_dir / "progress.csv") as fh:
        assert all(r["ratio"] for r in csv.DictReader(fh))  # the AO-SCA plan is the curve's reference


def test_same_seed_same_run(run, tmp_path, monkeypatch):
    out, _ = run
    monkeypatch.setenv("COISAC_NO_PROGRESS", "1")
    from train.main import main

    again = tmp_path / "again"
    main([*SMALL, *TINY, "--timesteps", "256", "--eval-every", "128", "--checkpoint-every", "0",
          "--env-opt", "mi_shield=true", "--seed", "3", "--out", str(again)])  # fmt: skip
    with open(again / "progress.csv") as fh:
        mine = [(r["timesteps"], r["sum_rate"], r["radar_mi"]) for r in csv.DictReader(fh)]
    with open(out / "progress.csv") as fh:
        first = [(r["timesteps"], r["sum_rate"], r["radar_mi"]) for r in csv.DictReader(fh)][: len(mine)]
    assert mine == first


def test_a_new_run_in_the_same_folder_starts_over(tmp_path, monkeypatch):
    monkeypatch.setenv("COISAC_NO_PROGRESS", "1")
    from train.main import main

    out = tmp_path / "r"
    argv = [*SMALL, *TINY, "--timesteps", "128", "--eval-every", "0", "--checkpoint-every", "128", "--out", str(out)]
    main(argv)
    main(argv)
    with open(out / "progress.csv") as fh:
        assert len(list(csv.DictReader(fh))) == 1
    assert [p.name for p in (out / "checkpoints").iterdir()] == ["model_128.zip"]


def test_help_lists_every_env_option_with_its_default(capsys):
    import inspect

    from coisac_env.gym_env import ENV_OPTIONS, CoISACEnv

    assert coisac(["train", "--help"]) == 0
    text = capsys.readouterr().out
    params = inspect.signature(CoISACEnv.__init__).parameters
    for name in ENV_OPTIONS:
        if name in ("scenario", "render_mode"):
            continue
        default = True if name == "mi_shield" else params[name].default
        assert f"  {name}={json.dumps(default)} " in text, name
    assert '  vec="batched" ' in text and '  scheduler="vote" ' in text
    assert "ippo" in text and "mappo" in text


def test_the_shield_default_is_the_same_in_train_and_demo():
    from eval.main import DEMO_ENV_OPTIONS
    from train.main import build_parser, config_from_args

    cfg = config_from_args(build_parser().parse_args([*SMALL, "--out", "x"]))
    assert cfg.env_kwargs == {"mi_shield": True} and DEMO_ENV_OPTIONS == {"mi_shield": True}
    off = config_from_args(build_parser().parse_args([*SMALL, "--out", "x", "--env-opt", "mi_shield=false"]))
    assert off.env_kwargs == {"mi_shield": False}
