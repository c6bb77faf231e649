"""The comparison: its numbers are those of `coisac evaluate` on the saved plans; files are written."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from agents.heuristics import GreedyPolicy, StraightPolicy
from coisac_env.cli import main as coisac
from coisac_env.plan import read_plan
from coisac_env.scenario import get_scenario
from eval.compare import format_table, run_comparison


def small(**kw):
    return get_scenario("paper-1", **{"num_slots": 8, "mi_min_bits": 6.0, "codebook.q": 3, "codebook.l": 4, **kw})


def plan_rollout(policy, scenario, episode):
    return policy.plan(scenario), 0.0


@pytest.fixture(scope="module")
def compared(tmp_path_factory):
    out = tmp_path_factory.mktemp("compare")
    scenarios = {"a": small(), "b": small(mi_min_bits=3.0)}
    policies = {"greedy": GreedyPolicy(), "straight": StraightPolicy()}
    summary, rows = run_comparison(scenarios, policies, 2, out, plan_rollout, reference="greedy")
    return out, summary, rows


def test_files_written(compared):
    out, summary, rows = compared
    for name in ("summary.csv", "episodes.csv", "results.json", "compare_a.png", "compare_b.png"):
        assert (out / name).is_file(), name
    data = json.loads((out / "results.json").read_text())
    assert [r["policy"] for r in data["summary"]] == ["greedy", "straight"]
    assert data["config"]["environment"]["packages"]["numpy"] == np.__version__
    assert len(data["episodes"]) == 2 * 2 * 2
    with open(out / "summary.csv") as fh:
        assert [r["policy"] for r in csv.DictReader(fh)] == ["greedy", "straight"]


def test_numbers_equal_coisac_evaluate_on_saved_plans(compared, capsys):
    out, summary, rows = compared
    for row in rows:
        capsys.readouterr()
        assert coisac(["evaluate", str(out / row["plan"]), "--json"]) == 0
        ev = json.loads(capsys.readouterr().out)
        assert ev["scheme"] == row["policy"]
        assert row["sum_rate"] == pytest.approx(ev["sum_rate"], rel=1e-12)
        assert row["radar_mi"] == pytest.approx(ev["radar_mi"], rel=1e-12)
        assert row["feasible"] == ev["feasible"]
        assert row["violations"] == sum(v["constraint"] != "radar_mi" for v in ev["violations"])
        ref = read_plan(out / "plans" / row["scenario"] / "greedy-0.json").evaluate().sum_rate
        assert row["ratio"] == pytest.approx(ev["sum_rate"] / ref, rel=1e-12)
    for s in summary:
        mine = [r for r in rows if r["policy"] == s["policy"]]
        assert s["sum_rate"] == pytest.approx(sum(r["sum_rate"] for r in mine) / len(mine), rel=1e-12)
        assert s["budget_met_share"] == 1.0
    assert summary[0]["ratio"] == pytest.approx(1.0)


def test_table_lists_every_policy(compared):
    _, summary, _ = compared
    table = format_table(summary, reference="greedy")
    assert "greedy" in table and "straight" in table and "/greedy" in table


def test_cli_compare_on_random_scenarios(tmp_path, capsys):
    out = tmp_path / "res"
    status = coisac([
        "compare", "--scenario", "paper-1", "--mi-min", "6", "--set", "num_slots=8", "--set", "codebook.q=3",
        "--set", "codebook.l=4", "--policies", "greedy,straight", "--episodes", "1", "--randomize",
        "--seeds", "100-101", "--out", str(out), "--no-figures",
    ])  # fmt: skip
    text = capsys.readouterr().out
    assert status == 0
    assert "2 random scenarios" in text and "greedy" in text
    data = json.loads((out / "results.json").read_text())
    assert sorted({r["scenario"] for r in data["episodes"]}) == ["seed-100", "seed-101"]
    for row in data["episodes"]:
        plan = read_plan(out / row["plan"])
        assert plan.scenario != small()  # held-out draws, not the base scenario
        assert row["sum_rate"] == pytest.approx(plan.evaluate().sum_rate, rel=1e-12)


def test_cli_compare_unknown_policy(tmp_path, capsys):
    assert coisac(["compare", "--policies", "greedy,oracle", "--out", str(tmp_path)]) == 2
    assert "unknown policy 'oracle'" in capsys.readouterr().err


class _FakeResult:
    def __init__(self, plan):
        self.plan, self.status, self.history = plan, "converged", [1, 2, 3]


def test_aosca_cache_keys_and_reuse(tmp_path, monkeypatch):
    import types

    from agents.aosca import AOSCAPolicy, cache_key

    calls = []

    def solve(scenario, scheme="proposed", **options):
        calls.append((scheme, options))
        return _FakeResult(GreedyPolicy().plan(scenario))

    import optimizer as real

    fake = types.SimpleNamespace(solve=solve, __file__=real.__file__)
    monkeypatch.setitem(__import__("sys").modules, "optimizer", fake)
    sc = small()
    pol = AOSCAPolicy(options={"max_iters": 2}, cache_dir=tmp_path)
    first = pol.plan(sc)
    assert calls == [("proposed", {"max_iters": 2})] and pol.last_status == "converged"
    assert first.scheme == "aosca" and first.extra["iterations"] == 3
    again = AOSCAPolicy(options={"max_iters": 2}, cache_dir=tmp_path).plan(sc)
    assert len(calls) == 1  # loaded from the cache
    np.testing.assert_array_equal(again.trajectory, first.trajectory)
    assert again.extra["solve_time_s"] == first.extra["solve_time_s"]
    variants = [(sc, "proposed", 2), (sc, "static", 2), (sc, "proposed", 3), (small(mi_min_bits=5.0), "proposed", 2)]
    keys = {cache_key(s, scheme, {"max_iters": it}, fingerprint="a") for s, scheme, it in variants}
    keys.add(cache_key(sc, "proposed", {"max_iters": 2}, fingerprint="b"))  # another optimizer version
    assert len(keys) == 5
    AOSCAPolicy(name="static", scheme="static", cache_dir=tmp_path).plan(sc)
    assert calls[-1] == ("static", {})


@pytest.fixture(scope="module")
def aosca_small(tmp_path_factory):
    import optimizer

    sc = small()
    result = optimizer.solve(sc, scheme="proposed", max_iter=2)
    return sc, result, tmp_path_factory.mktemp("cache")


def test_aosca_replay_reproduces_the_optimizers_sum_rate(aosca_small):
    from agents.aosca import AOSCAPolicy
    from agents.rollout import run_episode

    sc, result, cache = aosca_small
    target = result.plan.evaluate().sum_rate
    pol = AOSCAPolicy(options={"max_iter": 2}, cache_dir=cache)
    plan, seconds = run_episode(pol, sc)  # solves, caches, replays in CoISAC-v0 (replay_mode="full")
    assert plan.scheme == "aosca" and seconds > 0
    assert plan.evaluate().sum_rate == pytest.approx(target, rel=1e-6, abs=1e-6)
    assert plan.evaluate().feasible
    cached, again = run_episode(AOSCAPolicy(options={"max_iter": 2}, cache_dir=cache), sc)
    assert cached.evaluate().sum_rate == pytest.approx(target, rel=1e-6, abs=1e-6)
    assert again == pytest.approx(seconds)  # the cached solve time, not the load time


def test_compare_with_aosca_reference(aosca_small, tmp_path, capsys):
    sc, result, cache = aosca_small
    out = tmp_path / "res"
    args = ["compare", "--scenario", "paper-1", "--mi-min", "6", "--set", "num_slots=8", "--set", "codebook.q=3",
            "--set", "codebook.l=4", "--policies", "aosca,greedy", "--aosca-opt", "max_iter=2", "--cache", str(cache),
            "--episodes", "2", "--out", str(out), "--no-figures"]  # fmt: skip
    assert coisac(args) == 0
    text = capsys.readouterr().out
    assert "/aosca" in text
    data = json.loads((out / "results.json").read_text())
    aosca = [r for r in data["summary"] if r["policy"] == "aosca"][0]
    assert aosca["ratio"] == pytest.approx(1.0) and aosca["sum_rate"] == pytest.approx(result.plan.evaluate().sum_rate)
    # every plan is below the scenario's upper bound; the table says which search made the reference
    assert all(0 < row["bound_ratio"] <= 1 for row in data["summary"]) and data["config"]["aosca_search"] == "fast"
    assert "search=fast" in text and "/bound" in text
    for row in data["episodes"]:
        capsys.readouterr()
        assert coisac(["evaluate", str(out / row["plan"]), "--json"]) == 0
        ev = json.loads(capsys.readouterr().out)
        assert row["sum_rate"] == pytest.approx(ev["sum_rate"], rel=1e-12)


def test_compare_reports_progress_while_the_oracle_solves_and_fits_long_names(monkeypatch):
    """Progress lines before and during a plan policy's solve, cvxpy's RuntimeWarnings silenced,
    and a policy column as wide as the longest label."""
    import time
    import warnings

    from agents.rollout import run_episode
    from coisac_env.plan import straight_plan
    from eval import compare

    class SlowPlan:
        name = "a-rather-long-policy-label"

        def plan(self, scenario):
            # a RuntimeWarning attributed to a cvxpy module, as cvxpy's own are
            exec("import warnings; warnings.warn('dense', RuntimeWarning)", {"__name__": "cvxpy.expressions.leaf"})
            time.sleep(0.35)
            return straight_plan(scenario)

    monkeypatch.setattr(compare, "HEARTBEAT_S", 0.1)
    messages: list[str] = []
    sc = get_scenario("paper-1", **{"num_slots": 6, "mi_min_bits": 5.0, "codebook.q": 3, "codebook.l": 4})
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        summary, _ = compare.run_comparison({"s": sc}, {SlowPlan.name: SlowPlan()}, 1, None, run_episode,
                                            reference=None, progress=messages.append)  # fmt: skip
        warnings.warn("not cvxpy's", RuntimeWarning, stacklevel=1)  # others still show
    assert [str(w.message) for w in caught if issubclass(w.category, RuntimeWarning)] == ["not cvxpy's"]
    assert messages[0].startswith("s a-rather-long-policy-label: computing its plan")
    assert any("still working" in m for m in messages) and messages[-1].endswith("episode 0")
    table = compare.format_table(summary, reference=None).splitlines()
    assert table[2].startswith("a-rather-long-policy-label ") and len({len(line) for line in table}) == 1
