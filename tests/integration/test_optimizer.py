"""The AO loop and the benchmark schemes on small scenarios; paper-size runs are marked slow."""

import functools
import json

import numpy as np
import pytest

from coisac_env.cli import main
from coisac_env.errors import InputError
from coisac_env.physics import best_server_mask, channel_gains, evaluate
from coisac_env.plan import Plan, read_plan, straight_line_trajectory, write_plan
from coisac_env.scenario import get_scenario
from coisac_env.trajectories import greedy_trajectory
from optimizer import SCHEMES
from optimizer import solve as _solve

# These tests are about the AO-SCA loop itself (the paper's algorithm): no global search.
# The search is tested in tests/integration/test_search.py.
solve = functools.partial(_solve, search="none")

SMALL = {"num_slots": 8, "codebook": {"q": 3, "l": 4}, "mi_min_bits": 5.0}


@pytest.fixture(scope="module")
def small():
    return get_scenario("paper-1", **SMALL)


@pytest.fixture(scope="module")
def results(small):
    return {name: solve(small, name, max_iter=3) for name in SCHEMES}


def _check_plan(sc, plan: Plan):
    ev = evaluate(sc, plan.trajectory, plan.delta, plan.comm_power, plan.sensing_power)
    assert ev.feasible, ev.violations
    assert ev.radar_mi >= sc.mi_min_bits
    assert plan.metrics["feasible"] is True
    assert plan.metrics["sum_rate"] == pytest.approx(ev.sum_rate, rel=1e-12)


@pytest.mark.parametrize("name", list(SCHEMES))
def test_scheme_feasible_and_monotone(small, results, name):
    res = results[name]
    assert res.status in ("converged", "max_iter")
    _check_plan(small, res.plan)
    objs = [rec.objective for rec in res.history]
    assert all(b >= a for a, b in zip(objs, objs[1:], strict=False)), objs
    assert res.plan_dict["format"] == "coisac-plan/1" and res.plan_dict["scheme"] == name
    for rec in res.history[1:]:
        for info in rec.blocks.values():
            assert {"status", "time_s", "accepted"} <= set(info)


def test_proposed_improves_on_the_start(results):
    res = results["proposed"]
    assert res.history[-1].objective > res.history[0].objective


def test_benchmark_structure(small, results):
    sc = small
    static = results["static"].plan
    np.testing.assert_allclose(static.trajectory, straight_line_trajectory(sc))
    up = results["uniform-power"].plan
    np.testing.assert_allclose(up.comm_power, sc.p_comm_max_w / sc.num_uavs)
    flat = up.sensing_power.reshape(sc.num_slots, sc.num_bs, -1)
    assert np.all(np.ptp(flat, axis=-1) == 0.0)
    assert np.all(up.delta * flat.sum(axis=-1).max(axis=-1) <= sc.num_beams * sc.p_sense_max_w * (1 + 1e-9))
    ut = results["uniform-time"].plan
    assert np.ptp(ut.delta) == 0.0
    bs = results["best-server"].plan
    mask = best_server_mask(channel_gains(bs.trajectory, sc))
    assert np.all(bs.comm_power[~mask] == 0.0)
    assert np.all((bs.comm_power > 0).sum(axis=1) <= 1)


def test_proposed_at_least_static(results):
    assert results["proposed"].plan.metrics["sum_rate"] >= results["static"].plan.metrics["sum_rate"] * (1 - 1e-3)


@pytest.fixture(scope="module")
def single_starts(small):
    return {name: solve(small, "proposed", max_iter=3, init=(name,)) for name in ("straight", "bs-visit")}


def test_multi_start_at_least_each_single_start(small, results, single_starts):
    multi = results["proposed"]
    assert [s["name"] for s in multi.starts] == ["straight", "bs-visit"]
    assert multi.start in ("straight", "bs-visit")
    for name, single in single_starts.items():
        _check_plan(small, single.plan)
        assert single.start == name and len(single.starts) == 1
        assert multi.plan.metrics["sum_rate"] >= single.plan.metrics["sum_rate"] * (1 - 1e-9), name
    # the history is the winner's, each start's final objective is recorded, and the plan says so
    won = {s["name"]: s for s in multi.starts}[multi.start]
    assert won["objective"] == pytest.approx(multi.plan.metrics["sum_rate"], rel=1e-12)
    assert multi.history[0].blocks["init"]["start"] == multi.start
    assert set(multi.start_histories) == {"straight", "bs-visit"}
    assert multi.plan_dict["optimizer"]["start"] == multi.start
    assert len(multi.plan_dict["optimizer"]["starts"]) == 2
    for hist in multi.start_histories.values():
        objs = [rec.objective for rec in hist]
        assert all(b >= a for a, b in zip(objs, objs[1:], strict=False)), objs


def test_static_keeps_the_straight_line(small, results):
    assert [s["name"] for s in results["static"].starts] == ["straight"]
    res = solve(small, "static", max_iter=1, init=("bs-visit",))
    np.testing.assert_allclose(res.plan.trajectory, straight_line_trajectory(small))


def _env_plan(sc) -> Plan:
    """A plan as a learned policy would hand it over: the BS-visiting motion through the env."""
    from agents.heuristics import GreedyPolicy

    plan = GreedyPolicy().plan(sc)
    assert plan.evaluate().feasible
    return plan


def test_init_plan_never_below_its_own_sum_rate(small, tmp_path):
    start = _env_plan(small)
    own = start.evaluate().sum_rate
    res = solve(small, "proposed", max_iter=2, init_plan=start)
    _check_plan(small, res.plan)
    assert res.plan.metrics["sum_rate"] >= own * (1 - 1e-12)
    entry = {s["name"]: s for s in res.starts}["init_plan"]
    assert entry["init"] == "plan" and entry["objective"] >= own * (1 - 1e-12)
    assert res.start_histories["init_plan"][0].objective == pytest.approx(own, rel=1e-12)
    # the same from a file, and for a benchmark (which takes the trajectory only)
    path = write_plan(tmp_path / "start.json", start)
    res_f = solve(small, "proposed", max_iter=2, init_plan=str(path))
    assert res_f.plan.metrics["sum_rate"] == pytest.approx(res.plan.metrics["sum_rate"], rel=1e-9)
    res_b = solve(small, "best-server", max_iter=1, init_plan=path)
    _check_plan(small, res_b.plan)
    assert {s["name"]: s for s in res_b.starts}["init_plan"]["init"] == "plan trajectory"
    skipped = {s["name"]: s for s in solve(small, "static", max_iter=1, init_plan=path).starts}["init_plan"]
    assert skipped["status"] == "skipped"


def test_init_plan_infeasible_values_fall_back_to_its_trajectory(small):
    sc = small
    traj = greedy_trajectory(sc)
    zero = Plan(sc, traj, np.zeros(sc.num_slots), np.zeros((sc.num_slots, sc.num_bs, sc.num_uavs)),
                np.zeros((sc.num_slots, sc.num_bs, sc.num_beams)))  # fmt: skip
    assert not zero.evaluate().feasible  # no MI at all
    res = solve(sc, "proposed", max_iter=1, init_plan=zero, init=("straight",))
    _check_plan(sc, res.plan)
    entry = {s["name"]: s for s in res.starts}["init_plan"]
    assert entry["init"] == "plan trajectory" and entry["objective"] is not None


def test_init_plan_and_init_errors(small):
    other = get_scenario("paper-1", num_slots=6, codebook={"q": 3, "l": 4})
    with pytest.raises(InputError, match="num_slots"):
        solve(small, "proposed", init_plan=Plan(other, straight_line_trajectory(other), np.zeros(6),
                                                np.zeros((6, 3, 3)), np.zeros((6, 3, 12))))  # fmt: skip
    with pytest.raises(InputError, match="init"):
        solve(small, "proposed", init=("zigzag",))
    with pytest.raises(InputError):
        solve(small, "proposed", init_plan="/nonexistent/plan.json")


def test_per_uav_altitudes(small):
    sc = small.with_overrides(altitude_m=[70.0, 85.0, 100.0])
    res = solve(sc, "proposed", max_iter=2)
    _check_plan(sc, res.plan)


def test_infeasible_budget():
    sc = get_scenario("paper-1", **{**SMALL, "mi_min_bits": 1e6})
    res = solve(sc, "proposed", max_iter=2)
    assert res.status == "infeasible" and res.plan is None and res.plan_dict is None
    assert 0 < res.best_mi < 1e6


def test_unknown_option_or_scheme(small):
    from coisac_env.errors import InputError

    with pytest.raises(InputError):
        solve(small, "nope")
    with pytest.raises(InputError):
        solve(small, "proposed", bogus=1)


def test_cli_optimize(tmp_path, capsys):
    out = tmp_path / "plan.json"
    args = ["optimize", "--scenario", "paper-1", "--set", "num_slots=8", "--set", 'codebook={"q":3,"l":4}']
    assert main([*args, "--mi-min", "5", "--max-iter", "2", "--p-max", "12", "--quiet", "--out", str(out)]) == 0
    plan = read_plan(out)
    assert plan.scenario.p_comm_max_w == 12.0 and plan.scenario.p_sense_max_w == 12.0
    assert plan.evaluate().feasible
    assert json.loads(out.read_text())["metrics"]["feasible"] is True
    import cvxpy

    assert json.loads(out.read_text())["environment"]["packages"]["cvxpy"] == cvxpy.__version__  # what made it
    assert "sum rate" in capsys.readouterr().out
    assert main([*args, "--mi-min", "1e6", "--quiet", "--out", str(tmp_path / "no.json")]) == 3
    assert not (tmp_path / "no.json").exists()
    assert "infeasible" in capsys.readouterr().err
    assert main([*args, "--p-max", "-1", "--quiet"]) == 2
    assert main([*args, "--set", "bogus=1", "--quiet"]) == 2


def test_cli_optimize_init_plan(tmp_path, capsys):
    args = ["optimize", "--scenario", "paper-1", "--set", "num_slots=8", "--set", 'codebook={"q":3,"l":4}']
    base = tmp_path / "base.json"
    assert main([*args, "--mi-min", "5", "--max-iter", "1", "--init", "straight", "--quiet", "--out", str(base)]) == 0
    own = read_plan(base).evaluate().sum_rate
    capsys.readouterr()
    out = tmp_path / "warm.json"
    assert (
        main([*args, "--mi-min", "5", "--max-iter", "1", "--init-plan", str(base), "--quiet", "--out", str(out)]) == 0
    )
    assert "init_plan" in capsys.readouterr().out
    warm = read_plan(out)
    assert warm.evaluate().feasible and warm.evaluate().sum_rate >= own * (1 - 1e-12)
    assert main([*args, "--init-plan", str(tmp_path / "missing.json"), "--quiet"]) == 2
    assert main([*args, "--init", "zigzag", "--quiet"]) == 2


@pytest.mark.slow
@pytest.mark.parametrize("preset", ["paper-1", "paper-2"])
def test_paper_proposed_beats_benchmarks(preset):
    """The paper's claim, for the oracle as users get it (the global search before AO-SCA, the
    same search for every scheme): AO-SCA alone is a local method and may rank them otherwise."""
    sc = get_scenario(preset, mi_min_bits=100.0)
    res = {name: _solve(sc, name) for name in SCHEMES}
    best = res["proposed"].plan
    _check_plan(sc, best)
    for name, r in res.items():
        if r.plan is not None:
            _check_plan(sc, r.plan)
            assert best.metrics["sum_rate"] >= r.plan.metrics["sum_rate"] * (1 - 1e-9), name


@pytest.mark.slow
def test_paper_1_algorithm_1_moves_the_trajectories():
    """Issue 9: from either start the trajectory block itself bends the paths and raises the rate.

    Before the repair every q-step candidate was rejected (0.00 m moved): straight 979.98,
    bs-visit 1263.20, exactly the start's re-allocated value.
    """
    sc = get_scenario("paper-1", mi_min_bits=60.0)
    for name, start, floor in (
        ("straight", straight_line_trajectory(sc), 1100.0),
        ("bs-visit", greedy_trajectory(sc), 1400.0),
    ):
        res = solve(sc, "proposed", init=(name,), max_iter=10)
        _check_plan(sc, res.plan)
        assert res.plan.metrics["sum_rate"] >= floor, name
        moved = np.linalg.norm(res.plan.trajectory - start, axis=-1)
        assert moved.max() >= 20.0, name
        steps = [s for rec in res.history[1:] for s in rec.blocks["trajectory"]["moved_m"]]
        assert steps and sum(s["max"] for s in steps) >= moved.max() - 1e-9
        objs = [rec.objective for rec in res.history]
        assert all(b >= a for a, b in zip(objs, objs[1:], strict=False)), objs
