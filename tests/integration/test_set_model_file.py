"""`coisac train --arch set` with behaviour cloning on plans of several K and M, `--resume`, and
loading the saved set model without unpickling (agents/model_file.py) for `compare`."""

from __future__ import annotations

import json

import numpy as np
import pytest
from train_setup import SMALL, small

from agents.set_policy import ScenarioSampler
from coisac_env.cli import main as coisac
from coisac_env.plan import write_plan

TINY = ["--n-envs", "2", "--hp", "n_steps=64", "--hp", "batch_size=64", "--hp", "n_epochs=1"]
RAND = ["--env-opt", 'randomize={"k": [2, 3], "m": [2, 4], "mi": [3, 6]}', "--env-opt", "mi_shield=true"]


def _greedy_plan(sc):
    from agents.heuristics import GreedyPolicy
    from agents.rollout import run_episode

    return run_episode(GreedyPolicy(), sc, 0, {"mi_shield": True})[0]


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    import os

    os.environ["COISAC_NO_PROGRESS"] = "1"
    from train.main import main

    folder = tmp_path_factory.mktemp("setrun")
    sampler = ScenarioSampler(small(), k=(2, 3), m=(2, 4), mi_range=(3.0, 6.0))
    paths = []
    for seed in (0, 1):
        path = folder / f"plan{seed}.json"
        write_plan(path, _greedy_plan(sampler.draw_seeded(seed)))
        paths.append(str(path))
    out = folder / "run"
    words = [*SMALL, *TINY, *RAND, "--arch", "set", "--eval-every", "0", "--checkpoint-every", "128", "--out", str(out)]
    first = main([*words, "--timesteps", "128", "--pretrain", *paths, "--pretrain-epochs", "3",
                  "--pretrain-replays", "1"])  # fmt: skip
    return folder, out, words, first


def test_cloning_on_plans_of_other_sizes_is_recorded(run):
    _, out, _, first = run
    bc = json.loads((out / "bc.json").read_text())
    assert bc["pairs"] == 2 * 2 * 8  # 2 plans x (clean + 1 noisy replay) x 8 slots
    assert bc["action_mse_after"] < bc["action_mse_before"]
    assert first["timesteps"] == 128


def test_saved_set_model_loads_without_unpickling_and_acts_as_sb3s_loader(run):
    from stable_baselines3 import PPO

    from agents.registry import load_learned
    from agents.rollout import run_episode
    from agents.set_policy import SetPolicy

    _, out, _, _ = run
    safe = load_learned("set", out / "model.zip")
    assert isinstance(safe, SetPolicy)
    trusted = SetPolicy(PPO.load(str(out / "model.zip"), device="cpu").policy.mlp_extractor.net)
    for k, m in ((2, 2), (4, 3)):  # K = 4 was never trained on: the weights act on any K, M
        sc = ScenarioSampler(small(), k=(k,), m=(m,), mi_range=(3.0, 6.0)).draw_seeded(9)
        a = run_episode(safe, sc, 0, {"mi_shield": True})[0]
        b = run_episode(trusted, sc, 0, {"mi_shield": True})[0]
        np.testing.assert_array_equal(a.trajectory, b.trajectory)
        np.testing.assert_array_equal(a.delta, b.delta)


def test_resume_continues_a_set_run(run):
    from train.main import main

    _, out, words, _ = run
    assert main([*words, "--timesteps", "256", "--resume"])["timesteps"] == 256


def test_a_prior_run_saved_before_prior_fallback_existed_still_resumes(tmp_path):
    from train.main import main

    out = tmp_path / "old"
    words = [*SMALL, *TINY, *RAND, "--arch", "set", "--env-opt", "prior=ascent", "--eval-every", "0",
             "--checkpoint-every", "128", "--out", str(out)]  # fmt: skip
    assert main([*words, "--timesteps", "128"])["timesteps"] == 128
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["env_kwargs"].pop("prior_fallback") is False  # as a run of the fifth session recorded it
    (out / "config.json").write_text(json.dumps(cfg))
    assert main([*words, "--timesteps", "256", "--resume"])["timesteps"] == 256
    cfg["env_kwargs"]["prior_fallback"] = "yes"  # a bad value in the saved config: named, no traceback
    (out / "config.json").write_text(json.dumps(cfg))
    assert coisac(["train", *words, "--timesteps", "384", "--resume"]) == 2


def test_compare_runs_a_set_model_and_refuses_tampered_weights(run, tmp_path, capsys):
    folder, out, _, _ = run
    code = coisac(["compare", *SMALL, "--policies", f"set={out / 'model.zip'},greedy", "--episodes", "1",
                   "--no-figures", "--no-bound", "--out", str(tmp_path / "cmp")])  # fmt: skip
    assert code == 0
    rows = json.loads(next((tmp_path / "cmp").glob("*.json")).read_text())
    assert "set" in json.dumps(rows)
    cfg = json.loads((out / "config.json").read_text())
    cfg["env_kwargs"]["randomize"]["k"] = [2, 3, 4]  # a padding of 4 UAVs: the weights no longer fit
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "config.json").write_text(json.dumps(cfg))
    (bad / "model.zip").write_bytes((out / "model.zip").read_bytes())
    code = coisac(["compare", *SMALL, "--policies", f"set={bad / 'model.zip'}", "--episodes", "1", "--no-figures",
                   "--no-bound", "--out", str(tmp_path / "cmp2")])  # fmt: skip
    err = capsys.readouterr().err
    assert code == 2 and "Traceback" not in err and "weight" in err


def test_timesteps_zero_clones_only_and_needs_pretrain(run, tmp_path, capsys):
    from train.main import main

    folder, _, _, _ = run
    out = tmp_path / "bc-only"
    words = [*SMALL, *TINY, *RAND, "--arch", "set", "--eval-every", "0", "--checkpoint-every", "0", "--out", str(out)]
    result = main([*words, "--timesteps", "0", "--pretrain", str(folder / "plan0.json"), "--pretrain-epochs", "2"])
    assert result["timesteps"] == 0 and (out / "model.zip").is_file() and (out / "bc.json").is_file()
    code = coisac(["train", *words[:-2], "--out", str(tmp_path / "x"), "--timesteps", "0"])
    assert code == 2 and "timesteps" in capsys.readouterr().err


def test_a_prior_runs_rule_is_recorded_and_flown_after_loading(tmp_path):
    from agents.registry import load_learned
    from coisac_env.ascent import PLAIN_RULE
    from train.main import main

    out = tmp_path / "prior"
    rule = '{"slack": 0, "spare": "end", "screen": 0, "refine": false}'
    words = [*SMALL, *TINY, *RAND, "--arch", "set", "--env-opt", "prior=ascent", "--env-opt", f"prior_rule={rule}",
             "--env-opt", 'prior_portfolio=[{"slack": 2}]', "--env-opt", "prior_fallback=true",
             "--eval-every", "0", "--checkpoint-every", "0", "--timesteps", "0", "--out", str(out)]  # fmt: skip
    assert main(words)["timesteps"] == 0
    saved = json.loads((out / "config.json").read_text())["env_kwargs"]
    rule_saved = saved["prior_rule"]
    assert (
        rule_saved["slack"] == 0.0 and rule_saved["spare"] == "end" and rule_saved["scales"] == [1.0, 0.5]
    )  # every field
    assert saved["prior_portfolio"] == [{"slack": 2}] and saved["prior_fallback"] is True
    policy = load_learned("set", out / "model.zip")
    assert policy.rule == PLAIN_RULE and policy.env_kwargs["prior_portfolio"] == [{"slack": 2}]
    assert policy.env_kwargs["prior_fallback"] is True
    plan, _ = policy.run_episode(ScenarioSampler(small(), k=(2, 3), m=(2, 4), mi_range=(3.0, 6.0)).draw_seeded(5))
    # variants of the run's rule; the untrained residual is all zero: no prior-alone episode besides
    assert [r["rule"]["slack"] for r in plan.extra["portfolio"]["rules"]] == [0.0, 2.0]
    assert all(r["residual"] for r in plan.extra["portfolio"]["rules"])
    assert all(r["rule"]["spare"] == "end" for r in plan.extra["portfolio"]["rules"])
    assert coisac(["train", *words[:-2], "--out", str(tmp_path / "bad"), "--env-opt", 'prior_rule={"slack": -1}']) == 2
    bad = 'prior_portfolio=[{"screen": -1}]'
    assert coisac(["train", *words[:-2], "--out", str(tmp_path / "bad2"), "--env-opt", bad]) == 2
    assert coisac(["train", *words[:-2], "--out", str(tmp_path / "bad3"), "--env-opt", "prior_fallback=1"]) == 2


def test_heldout_scores_against_cached_oracles_of_the_held_out_seeds(run, tmp_path):
    from agents.ascent import AscentPolicy
    from agents.set_policy import HELDOUT_SEED0
    from bench.set_heldout import heldout_rows, markdown
    from coisac_env.errors import InputError

    _, out, _, _ = run
    sampler = ScenarioSampler(small(), k=(2, 3), m=(2, 4), mi_range=(3.0, 6.0))  # the run's base and ranges
    refs = {}
    for seed in (HELDOUT_SEED0, HELDOUT_SEED0 + 1):
        plan = _greedy_plan(sampler.draw_seeded(seed))  # stands in for the oracle
        write_plan(tmp_path / f"oracle-{seed}.json", plan)
        refs[seed] = plan.evaluate().sum_rate
    rows = heldout_rows(out / "model.zip", 2, tmp_path)
    assert [r["seed"] for r in rows] == list(refs)
    for r in rows:
        assert r["oracle"] == pytest.approx(refs[r["seed"]]) and r["greedy"] == pytest.approx(refs[r["seed"]])
        assert r["oracle_share"] == pytest.approx(r["sum_rate"] / refs[r["seed"]])
        assert r["decision_cpu_ms_per_slot"] > 0 and r["portfolio_flown"] is None and r["residual_flown"]
    assert markdown(rows).count("\n") == 3
    with pytest.raises(InputError, match="--portfolio: .* not trained with prior=ascent"):
        heldout_rows(out / "model.zip", 2, tmp_path, portfolio=True)
    with pytest.raises(InputError, match="--fallback: .* not trained with prior=ascent"):
        heldout_rows(out / "model.zip", 2, tmp_path, fallback=True)
    # with a second folder the reference is the stronger plan of each seed
    second = tmp_path / "second"
    second.mkdir()
    other = {}
    for seed in refs:
        plan = AscentPolicy().plan(sampler.draw_seeded(seed))
        write_plan(second / f"oracle-{seed}.json", plan)
        other[seed] = plan.evaluate().sum_rate
    for row in heldout_rows(out / "model.zip", 2, [tmp_path, second]):
        seed = row["seed"]
        assert row["oracle"] == pytest.approx(max(refs[seed], other[seed])) and row["ascent"] == pytest.approx(
            other[seed]
        )
        assert row["oracle_dir"] == str(second if other[seed] > refs[seed] else tmp_path)
    # an oracle file of another scenario is refused
    first = (tmp_path / f"oracle-{HELDOUT_SEED0}.json").read_bytes()
    (tmp_path / f"oracle-{HELDOUT_SEED0 + 1}.json").write_bytes(first)
    with pytest.raises(InputError, match="another scenario"):
        heldout_rows(out / "model.zip", 2, tmp_path)
