"""``coisac benchmark``: the numbers come from the saved plans, the intervals are Student t,
model selection never sees the test layouts, reruns resume from the cache."""

from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest

from coisac_env.errors import InputError
from coisac_env.plan import read_plan
from eval import benchmark as B

TINY = {"num_slots": 8, "codebook": {"q": 3, "l": 4}, "mi_min_bits": 5.0}


@pytest.fixture
def tiny_suite(monkeypatch):
    monkeypatch.setitem(
        B.SUITES,
        "tiny",
        lambda: (
            B.Case("tiny", "paper-1", TINY),
            B.Case(
                "tiny-rand",
                "paper-1",
                TINY,
                test_layouts=(100, 101),
                validation_layouts=(200,),
                train_env={"randomize": True},
            ),
        ),  # fmt: skip
    )
    return "tiny"


def test_confidence_interval_is_student_t():
    # mean 2, sample sd 1, n = 3: t_{0.975, 2} = 4.302653 (tables)
    assert B.confidence_interval([1.0, 2.0, 3.0]) == pytest.approx(4.302653 / math.sqrt(3), rel=1e-6)
    assert B.confidence_interval([5.0]) is None
    # None is skipped: values 1, 3 (sd sqrt(2), n = 2) give t_{0.975, 1} = 12.706205
    assert B.confidence_interval([1.0, None, 3.0]) == pytest.approx(12.706205, rel=1e-6)


def test_cases_keep_validation_and_test_layouts_apart():
    with pytest.raises(InputError, match="also test layouts"):
        B.Case("x", "paper-1", test_layouts=(1, 2), validation_layouts=(2, 3))
    with pytest.raises(InputError, match="validation layouts"):
        B.Case("x", "paper-1", test_layouts=(1, 2))
    with pytest.raises(InputError, match="plain name"):
        B.Case("../x", "paper-1")
    paper = {c.name: c for c in B.SUITES["paper"]()}
    assert {"paper-1-r60", "paper-1-r100", "paper-2-r60", "paper-2-r100", "random-bs", "tight"} <= set(paper)
    rnd = paper["random-bs"]
    assert len(rnd.test_layouts) == 10 and not set(rnd.test_layouts) & set(rnd.validation_layouts)
    assert paper["tight"].base().mi_min_bits == 150.0 and paper["tight"].scenario == "paper-2"
    assert B.SUITES["tight"]() == (paper["tight"],)  # the tight suite is the paper suite's tight case alone
    test = rnd.test_scenarios()
    assert len(test) == 10 and all(not np.allclose(sc.bs_xy, rnd.base().bs_xy) for sc in test.values())


def test_config_rejects_bad_values():
    with pytest.raises(InputError, match="--policies"):
        B.BenchmarkConfig(policies=("nope",))
    with pytest.raises(InputError, match="--seeds"):
        B.BenchmarkConfig(seeds=0)
    with pytest.raises(InputError, match="--suite"):
        B.BenchmarkConfig(suite="nope")
    with pytest.raises(InputError, match="--cases"):
        B.BenchmarkConfig(cases=("nope",))


def test_tiny_benchmark_numbers_come_from_the_plans(tiny_suite, tmp_path, monkeypatch):
    cfg = B.BenchmarkConfig(suite=tiny_suite, policies=("ppo",), seeds=2, timesteps=256, n_envs=2, search="none")
    out = tmp_path / "bench"
    summary, runs = B.run_benchmark(cfg, out, progress=False)
    for name in (
        "summary.csv",
        "runs.csv",
        "benchmark.json",
        "benchmark.md",
        "benchmark.png",
        "benchmark_scenarios.png",
    ):
        assert (out / name).is_file()
    env = json.loads((out / "benchmark.json").read_text())["config"]["environment"]
    assert env["packages"]["numpy"] == np.__version__ and env["packages"]["clarabel"]
    # every run row is its saved plan's evaluation, its share the ratio to the oracle's saved plan
    for row in runs:
        ev = read_plan(out / row["plan"]).evaluate()
        assert row["sum_rate"] == pytest.approx(ev.sum_rate, rel=1e-12)
        oracle = read_plan(out / f"plans/{row['case']}/{row['scenario']}/aosca.json").evaluate().sum_rate
        assert row["oracle_share"] == pytest.approx(ev.sum_rate / oracle, rel=1e-12)
        assert row["bound_share"] is None or row["bound_share"] <= 1.0
    # per case and policy: the mean over seeds of the per-seed mean over test scenarios
    rows = {(r["case"], r["policy"]): r for r in summary}
    rand = [r for r in runs if r["case"] == "tiny-rand" and r["policy"] == "ppo"]
    assert len(rand) == 4 and {r["scenario"] for r in rand} == {"layout-100", "layout-101"}
    per_seed = [np.mean([r["oracle_share"] for r in rand if r["seed"] == s]) for s in (0, 1)]
    got = rows["tiny-rand", "ppo"]
    assert got["oracle_share"] == pytest.approx(np.mean(per_seed), rel=1e-12)
    half = 12.706205 * np.std(per_seed, ddof=1) / math.sqrt(2)
    assert got["oracle_share_ci95"] == pytest.approx(half, rel=1e-6)
    assert got["oracle_share_min"] == min(r["oracle_share"] for r in rand)  # the worst episode of any seed
    assert rows["tiny", "aosca"]["oracle_share_min"] == pytest.approx(1.0)
    from eval import benchmark_report as R

    assert R._least([0.9, None, 1.0]) is None and R._least([0.9, 0.8]) == 0.8  # an episode without a number: none
    assert R._least([0.9, float("nan")]) is None and R._least([]) is None
    md = (out / "benchmark.md").read_text()
    assert "| lowest |" in md.splitlines()[0] and f"{100 * got['oracle_share_min']:.1f} %" in md
    # no case with several test scenarios: no per-scenario figure (an earlier one removed)
    R._scenario_figure(out / "benchmark_scenarios.png", [r for r in runs if r["case"] == "tiny"])
    assert not (out / "benchmark_scenarios.png").exists()
    assert rows["tiny", "aosca"]["oracle_share"] == pytest.approx(1.0) and rows["tiny", "aosca"]["seeds"] == 0
    # selection on the validation layout only (test layouts never scored before the choice)
    task = next(json.loads(p.read_text()) for p in (out / "tasks").glob("*.json")
                if json.loads(p.read_text())["task"].get("algo") == "ppo"
                and json.loads(p.read_text())["task"]["case"]["name"] == "tiny-rand")  # fmt: skip
    assert task["task"]["case"]["validation_layouts"] == [200]
    with open(out / "summary.csv") as f:
        assert [r["policy"] for r in csv.DictReader(f)][:6] == [
            "aosca",
            "ascent",
            "ascent+portfolio",
            "greedy",
            "straight",
            "ppo",
        ]
    # a rerun resumes: nothing is trained or solved again, the same numbers come back
    monkeypatch.setattr(B, "run_task", lambda *a, **k: pytest.fail("a cached task ran again"))
    again, _ = B.run_benchmark(cfg, out, progress=False)
    assert again == summary


def test_cli_bad_input_exits_2(tmp_path, capsys):
    from coisac_env.cli import main

    assert main(["benchmark", "--out", str(tmp_path / "b"), "--policies", "nope"]) == 2
    assert "--policies" in capsys.readouterr().err
    assert main(["benchmark", "--out", str(tmp_path / "b"), "--suite", "nope"]) == 2
    assert main(["benchmark", "--out", str(tmp_path / "b"), "--workers", "0", "--policies", ""]) == 2


def test_a_failed_task_is_reported_and_not_cached(tiny_suite, tmp_path, monkeypatch):
    cfg = B.BenchmarkConfig(suite=tiny_suite, cases=("tiny",), policies=("ppo",), seeds=1, timesteps=256, n_envs=2,
                            search="none")  # fmt: skip
    real = B.run_task

    def flaky(task, out):
        if task["kind"] == "train":
            raise RuntimeError("training diverged")
        return real(task, out)

    monkeypatch.setattr(B, "run_task", flaky)
    out = tmp_path / "bench"
    with pytest.raises(B.BenchmarkError, match="tiny ppo seed 0: RuntimeError: training diverged") as info:
        B.run_benchmark(cfg, out, progress=False)
    assert len(info.value.messages) == 1
    assert len(list((out / "tasks").glob("*.json"))) == 1  # the reference task only
    assert (out / "summary.csv").is_file()  # the rest is written
    monkeypatch.setattr(B, "run_task", real)
    summary, _ = B.run_benchmark(cfg, out, progress=False)  # the rerun retries the failed task
    assert [r["policy"] for r in summary] == ["aosca", "ascent", "ascent+portfolio", "greedy", "straight", "ppo"]


def test_ray_backend_gives_the_local_numbers(tiny_suite, tmp_path):
    pytest.importorskip("ray")
    cfg = B.BenchmarkConfig(suite=tiny_suite, cases=("tiny",), policies=(), seeds=1, search="none")
    local, _ = B.run_benchmark(cfg, tmp_path / "local", progress=False)
    remote, _ = B.run_benchmark(cfg, tmp_path / "ray", backend="ray", workers=2, progress=False)

    def strip(rows):
        return [{k: v for k, v in r.items() if k != "decision_ms_per_slot"} for r in rows]

    assert strip(remote) == strip(local)


def test_bc_policy_is_pretrained_on_the_cases_oracle_plan(tiny_suite, tmp_path):
    cfg = B.BenchmarkConfig(suite=tiny_suite, cases=("tiny",), policies=("ppo+bc",), seeds=1, timesteps=256,
                            n_envs=2, search="none")  # fmt: skip
    out = tmp_path / "bench"
    summary, runs = B.run_benchmark(cfg, out, progress=False)
    run = out / "runs" / "tiny" / "ppo+bc-s0"
    bc = json.loads((run / "bc.json").read_text())
    oracle_file = next((out / "cache" / "aosca").glob("*.json"))
    config = json.loads((run / "config.json").read_text())
    assert config["pretrain"] == [str(oracle_file)] and config["algo"] == "ppo"
    assert bc and [r["policy"] for r in summary][-1] == "ppo+bc"
    with pytest.raises(InputError, match="--policies"):
        B.BenchmarkConfig(policies=("ppo+xx",))


def test_the_set_policy_trains_on_random_missions_and_is_tested_on_every_case(tiny_suite, tmp_path, monkeypatch):
    cases = B.SUITES[tiny_suite]()  # and a case of random missions, which only set policies fly
    monkeypatch.setitem(B.SUITES, tiny_suite, lambda: (*cases, B.Case("tiny-missions", "paper-1", TINY,
                        test_layouts=(1_000_000,), validation_layouts=(1_000_100,), draw="missions",
                        mission_mi_bits=(2.0, 4.0))))  # fmt: skip
    labels = ("set", "set+portfolio", "set+fallback")
    cfg = B.BenchmarkConfig(suite=tiny_suite, policies=labels, seeds=1, timesteps=128, n_envs=2, search="none")
    assert [t.get("labels") for t in B.make_tasks(cfg) if t["kind"] == "train"] == [list(labels)] * 3
    again = B.BenchmarkConfig(**{**cfg.__dict__, "policies": ("set+fallback", "set", "set+portfolio")})
    assert B.make_tasks(again) == B.make_tasks(cfg)  # one task whatever the order of --policies
    out = tmp_path / "bench"
    scored = []  # each selection's policy options and scenarios
    real_score = B._score

    def score(policy, scenarios):
        kw = policy.env_kwargs
        scored.append((policy.name, bool(kw["prior_portfolio"]), kw["prior_fallback"], sorted(scenarios)))
        return real_score(policy, scenarios)

    monkeypatch.setattr(B, "_score", score)
    summary, runs = B.run_benchmark(cfg, out, progress=False)
    rows = [r for r in runs if r["policy"] == "set"]
    assert {r["case"] for r in rows} == {"tiny", "tiny-rand", "tiny-missions"} and len(rows) == 4  # 1 + 2 + 1
    # each label selects with its own episodes: on the validation scenarios, or on a fixed case's own
    # scenario where it plays otherwise than the training's evaluations (set: best_model.zip as kept)
    own = {"set": (False, False), "set+portfolio": (True, False), "set+fallback": (True, True)}
    assert all(own[name] == (pf, fb) for name, pf, fb, _ in scored)
    for case, where in (("tiny", ["tiny"]), ("tiny-rand", ["layout-200"]), ("tiny-missions", ["mission-1000100"])):
        want = [n for n in labels if case != "tiny" or n != "set"]
        assert sorted(n for n, *_, s in scored if s == where) == sorted(want * 2)  # both candidates each
    # one training per case and seed serves the three; each label plays the model's episodes its own way
    from agents.registry import load_learned

    assert sorted(p.name for p in (out / "runs" / "tiny").iterdir()) == ["set_set+portfolio_set+fallback-s0"]
    by = {(r["case"], r["scenario"], r["policy"]): r for r in runs if r["policy"] in labels}
    assert set(by) == {(r["case"], r["scenario"], p) for r in rows for p in labels}
    for r in rows:
        sc = read_plan(out / f"plans/{r['case']}/{r['scenario']}/set-s0.json").scenario
        arms = []
        for label in labels:
            plan = read_plan(out / f"plans/{r['case']}/{r['scenario']}/{label}-s0.json")
            assert plan.scenario == sc and by[r["case"], r["scenario"], label]["budget_met"]
            arms.append(len(plan.extra.get("portfolio", {}).get("rules", [])))
            assert by[r["case"], r["scenario"], label]["sum_rate"] == pytest.approx(plan.evaluate().sum_rate, rel=1e-12)
        # the prior alone under each rule too, unless the model chosen is the untrained (all-zero) residual
        chosen = load_learned("set", out / by[r["case"], r["scenario"], "set+fallback"]["model"])
        assert arms == [0, 8, 8 if chosen.forward.silent else 16]
        # on the same weights: the portfolio never below the rule alone, the fallback never below the portfolio
        model = load_learned("set", out / by[r["case"], r["scenario"], "set"]["model"])
        rates = [model.run_episode(sc, 0, B.SET_EPISODES[label])[0].evaluate().sum_rate for label in labels]
        assert rates[2] >= rates[1] * (1 - 1e-12) and rates[1] >= rates[0] * (1 - 1e-12)
    for case in ("tiny", "tiny-rand", "tiny-missions"):
        saved = json.loads((out / "runs" / case / "set_set+portfolio_set+fallback-s0" / "config.json").read_text())
        assert saved["arch"] == "set" and saved["env_kwargs"]["prior"] == "ascent"
        assert saved["env_kwargs"]["randomize"]["k"] == [2, 3, 4] and saved["env_kwargs"]["prior_portfolio"] == []
    # the missions are the set sampler's: those of bench.set_heldout and bench.set_oracles
    from agents.set_policy import ScenarioSampler

    mission = B.SUITES[tiny_suite]()[2].test_scenarios()["mission-1000000"]
    assert mission == ScenarioSampler(B.SUITES[tiny_suite]()[2].base(), mi_range=(2.0, 4.0)).draw_seeded(1_000_000)
    transfer = B.SUITES["transfer"]()[0]
    assert transfer.draw == "missions" and len(transfer.test_layouts) == 20 and transfer.test_layouts[0] == 1_000_000
    with pytest.raises(InputError, match="ppo cannot fly case heldout-missions"):
        B.BenchmarkConfig(suite="transfer", policies=("set", "ppo"))
    with pytest.raises(InputError, match="draw: expected one of layouts, missions"):
        B.Case("x", "paper-1", draw="lanes")
    with pytest.raises(InputError, match="mission_mi_bits: expected"):
        B.Case("x", "paper-1", mission_mi_bits=(5.0, 1.0))
    with pytest.raises(InputError, match="set"):
        B.BenchmarkConfig(policies=("set+bc",))
