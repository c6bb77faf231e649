"""The global trajectory search (optimizer.search) and the re-allocation judge (optimizer.reallocate).

References: the physics' evaluate (every returned plan), a brute-force grid over one UAV's hover
point on a tiny instance, the env allocator and the sensing-time block called directly.
"""

import itertools

import numpy as np
import pytest

from coisac_env.allocation import optimize_comm_power
from coisac_env.errors import InputError
from coisac_env.physics import channel_gains, evaluate
from coisac_env.physics.comm import best_server_mask
from coisac_env.scenario import get_scenario
from coisac_env.trajectories import greedy_trajectory, straight_line_trajectory
from optimizer import SCHEMES, solve
from optimizer.blocks.sensing_time import solve_sensing_time
from optimizer.reallocate import reallocate
from optimizer.search import SearchOptions, SlotProxy, route_trajectory, search

SMALL = {"num_slots": 8, "codebook": {"q": 3, "l": 4}, "mi_min_bits": 5.0}


@pytest.fixture(scope="module")
def small():
    return get_scenario("paper-1", **SMALL)


def _feasible(sc, plan_like):
    ev = evaluate(sc, plan_like.traj, plan_like.delta, plan_like.comm_power, plan_like.sensing_power)
    return ev


def test_reallocate_is_the_allocator_plus_the_sensing_time_block(small):
    sc = small
    traj = greedy_trajectory(sc)
    a = reallocate(sc, traj)
    eta, _ = optimize_comm_power(channel_gains(traj, sc), sc.p_comm_max_w, sc.noise_uav_w)
    np.testing.assert_allclose(a.comm_power, eta)
    delta, eta_s, res = solve_sensing_time(sc, traj, eta, None, sc.mi_min_bits * (1 + 2e-3))
    np.testing.assert_allclose(a.delta, delta)
    np.testing.assert_allclose(a.sensing_power, eta_s)
    ev = _feasible(sc, a)
    assert ev.feasible and a.sum_rate == pytest.approx(ev.sum_rate, rel=1e-12)
    # the fast (ranking) schedule is feasible too, and not above the full one by more than rounding
    f = reallocate(sc, traj, fast=True)
    assert _feasible(sc, f).feasible and f.sum_rate <= a.sum_rate * (1 + 1e-9)


def test_reallocate_respects_each_schemes_freedoms(small):
    sc = small
    traj = greedy_trajectory(sc)
    up = reallocate(sc, traj, scheme=SCHEMES["uniform-power"])
    np.testing.assert_allclose(up.comm_power, sc.p_comm_max_w / sc.num_uavs)
    assert np.ptp(up.sensing_power, axis=-1).max() == 0.0 and np.ptp(up.delta) == 0.0
    ut = reallocate(sc, traj, scheme=SCHEMES["uniform-time"])
    assert np.ptp(ut.delta) == 0.0
    bs = reallocate(sc, traj, scheme=SCHEMES["best-server"])
    mask = best_server_mask(channel_gains(traj, sc))
    assert np.all(bs.comm_power[~mask] == 0.0)
    for a in (up, ut, bs):
        assert _feasible(sc, a).feasible


def test_route_trajectory_kinematics(small):
    sc = small.with_overrides(num_slots=20)
    for k in range(sc.num_uavs):
        for wps in ([], [sc.bs_xy[0]], [sc.bs_xy[1], sc.bs_xy[2]]):
            path = route_trajectory(sc, k, np.asarray(wps).reshape(-1, 2))
            if path is None:
                continue
            np.testing.assert_array_equal(path[0], sc.start_xy[k])
            np.testing.assert_array_equal(path[-1], sc.end_xy[k])
            assert np.linalg.norm(np.diff(path, axis=0), axis=1).max() <= sc.max_step_m
            for w in wps:  # it hovers at each waypoint (at least one slot there)
                assert np.linalg.norm(path - w, axis=1).min() < 1e-6
    # too long for the mission: None
    far = np.array([[1e5, 0.0]])
    assert route_trajectory(sc, 0, far) is None


def test_proxy_tables_against_the_physics(small):
    """The proxy's r and MI(d) of a slot state are the allocator's and water-filling's values."""
    sc = small
    traj = greedy_trajectory(sc)
    proxy = SlotProxy(sc, SCHEMES["proposed"], delta_grid=5)
    r, mi = proxy.tables(traj)
    eta, val = optimize_comm_power(channel_gains(traj, sc), sc.p_comm_max_w, sc.noise_uav_w)
    np.testing.assert_allclose(r, val, rtol=1e-9)
    assert np.all(mi[0] == 0.0) and np.all(np.diff(mi, axis=0) >= -1e-9)  # MI grows with delta
    lam = proxy.multiplier(r, mi, sc.mi_min_bits)
    g = ((1 - proxy.grid)[:, None] * r + lam * mi).argmax(axis=0)
    assert mi[g, np.arange(sc.num_slots)].sum() >= sc.mi_min_bits


def test_search_beats_or_matches_its_starts_and_is_feasible(small):
    sc = small
    res = search(sc, SCHEMES["proposed"])
    a = res.allocation
    assert _feasible(sc, a).feasible
    for start in (greedy_trajectory(sc), straight_line_trajectory(sc)):
        assert a.sum_rate >= reallocate(sc, start).sum_rate
    rates = [st["sum_rate"] for st in res.stages]
    assert all(b >= a for a, b in itertools.pairwise(rates))
    assert [st["stage"] for st in res.stages] == ["starts", "routes", "offsets", "dp", "pattern"]


def test_search_against_brute_force_hover_point():
    """K = 1, M = 1: one UAV over one BS. A brute-force grid over a common hover point (every
    slot but the endpoints at that point when reachable) never beats the search."""
    sc = get_scenario(
        "paper-1", num_slots=6, duration_s=6.0, codebook={"q": 2, "l": 4}, mi_min_bits=2.0,
        bs_positions_m=[[60.0, 0.0]], start_m=[[0.0, 0.0]], end_m=[[100.0, 0.0]], altitude_m=[80.0],
    )  # fmt: skip
    best = -np.inf
    for x in np.linspace(0, 100, 21):
        for y in np.linspace(-40, 40, 17):
            wp = np.array([[x, y]])
            path = route_trajectory(sc, 0, wp)
            if path is None:
                continue
            best = max(best, reallocate(sc, path[:, None, :]).sum_rate)
    assert np.isfinite(best)
    found = search(sc, SCHEMES["proposed"], SearchOptions.level("full"))
    assert found.allocation.sum_rate >= best * (1 - 1e-4)


def test_solve_with_search_never_below_the_paper_algorithm(small):
    none = solve(small, "proposed", search="none", max_iter=2)
    fast = solve(small, "proposed", search="fast", max_iter=2)
    assert fast.plan.evaluate().feasible
    assert fast.plan.metrics["sum_rate"] >= none.plan.metrics["sum_rate"] * (1 - 1e-9)
    assert fast.search["level"] == "fast" and fast.search["stages"]
    assert fast.start == "search" and fast.plan.extra["optimizer"]["search"] == "fast"
    objs = [rec.objective for rec in fast.history]
    assert all(b >= a for a, b in itertools.pairwise(objs))


def test_fast_searches_from_both_start_sets_and_keeps_the_best(small):
    from agents.ascent import AscentPolicy
    from coisac_env.ascent import ascent_trajectory

    res = solve(small, "proposed", search="fast", max_iter=1)
    assert {st["start"] for st in res.search["stages"]} == {"own", "ascent"}
    assert res.search["search_names"] == ["own", "ascent"]
    own, with_ascent = res.search["searches"]
    # each is the search run directly from its start set
    assert own == search(small, SCHEMES["proposed"]).allocation.sum_rate
    direct = search(small, SCHEMES["proposed"], starts=[ascent_trajectory(small)]).allocation.sum_rate
    assert with_ascent == direct
    best = res.plan.metrics["sum_rate"]
    assert res.plan.evaluate().feasible and best >= max(own, with_ascent) * (1 - 1e-9)
    assert len(res.search["polished"]) == 2 and best >= max(r for r in res.search["polished"] if r) * (1 - 1e-12)
    assert best >= AscentPolicy().plan(small).evaluate().sum_rate * (1 - 1e-9)


@pytest.mark.slow
def test_the_oracle_is_not_below_the_ascent_heuristic_where_its_own_starts_were():
    # held-out seed 1000019 (K = 4, M = 2): the search from its own starts alone gave 1592.1,
    # the ascent heuristic 1642.6 (docs/learning.md)
    from agents.ascent import AscentPolicy
    from agents.set_policy import ScenarioSampler

    sc = ScenarioSampler(get_scenario("paper-1")).draw_seeded(1000019)
    res = solve(sc, "proposed", search="fast")
    heuristic = AscentPolicy().plan(sc).evaluate().sum_rate
    assert res.plan.evaluate().feasible and heuristic <= res.plan.metrics["sum_rate"] * (1 + 1e-9)
    assert res.search["polished"][res.search["won"]] == res.plan.metrics["sum_rate"]


@pytest.mark.parametrize("scheme", ["uniform-time", "best-server", "uniform-power"])
def test_benchmarks_take_the_same_search(small, scheme):
    res = solve(small, scheme, search="fast", max_iter=1)
    assert res.plan.evaluate().feasible and res.search["level"] == "fast"
    assert res.plan.scheme == scheme


def test_static_ignores_the_search_and_bad_levels_fail(small):
    res = solve(small, "static", search="fast", max_iter=1)
    assert res.search == {}
    np.testing.assert_allclose(res.plan.trajectory, straight_line_trajectory(small))
    with pytest.raises(InputError, match="search"):
        solve(small, "proposed", search="deep")
    with pytest.raises(InputError, match="init"):
        solve(small, "proposed", search="fast", init=("zigzag",))


@pytest.mark.slow
@pytest.mark.parametrize(("preset", "floor"), [("paper-1", 1400.0), ("paper-2", 1400.0)])
def test_paper_fast_search_targets(preset, floor):
    sc = get_scenario(preset, mi_min_bits=60)
    res = solve(sc, "proposed", search="fast")
    assert res.plan.evaluate().feasible and res.plan.metrics["sum_rate"] >= floor


def test_cli_optimize_search_and_certified_gap(tmp_path, capsys):
    import json

    from coisac_env.cli import main

    out = tmp_path / "p.json"
    base = ["optimize", "--scenario", "paper-1", "--set", "num_slots=8", "--set", "codebook.q=3", "--set",
            "codebook.l=4", "--mi-min", "5", "--max-iter", "1", "--quiet", "--out", str(out)]  # fmt: skip
    assert main(base) == 0
    text = capsys.readouterr().out
    assert "search fast" in text and "certified within" in text
    returned = text.split("returned: ")[1].splitlines()[0]  # AO-SCA's own plan, or which search won
    start = json.loads(out.read_text())["optimizer"]["start"]
    assert returned == "AO-SCA alone" if start != "search" else returned in (
        "AO-SCA from the search plan (own starts)", "AO-SCA from the search plan (ascent starts)")  # fmt: skip
    info = json.loads(out.read_text())["optimizer"]
    assert info["search"] == "fast" and 0 <= info["certified_gap"] < 1
    assert info["upper_bound"] >= json.loads(out.read_text())["metrics"]["sum_rate"]
    assert main([*base, "--search", "none", "--no-bound"]) == 0
    text = capsys.readouterr().out
    assert "search fast" not in text and "certified" not in text
    assert main([*base, "--search", "deep"]) == 2


def test_the_summary_names_the_search_that_won():
    from optimizer.cli import returned_text

    fast = {"search_names": ["own", "ascent"], "won": 1}
    assert returned_text("search", fast) == "AO-SCA from the search plan (ascent starts)"
    assert returned_text("search", {**fast, "won": 0}) == "AO-SCA from the search plan (own starts)"
    assert returned_text("search", {"search_names": ["own", "ascent", "full"], "won": 2}) == (
        "AO-SCA from the search plan (the full stages)"
    )
    assert returned_text("uniform", fast) == "AO-SCA alone"
    assert returned_text("search", {"search_names": ["own"], "won": 3}) == "AO-SCA from the search plan"


def test_search_in_a_process_gives_the_same_plan(small, monkeypatch):
    monkeypatch.setenv("COISAC_SEARCH_PROCESS", "1")
    beside = solve(small, "proposed", max_iter=1)
    monkeypatch.setenv("COISAC_SEARCH_PROCESS", "0")
    here = solve(small, "proposed", max_iter=1)
    np.testing.assert_array_equal(beside.plan.trajectory, here.plan.trajectory)
    assert beside.plan.metrics["sum_rate"] == here.plan.metrics["sum_rate"]
    assert [st["sum_rate"] for st in beside.search["stages"]] == [st["sum_rate"] for st in here.search["stages"]]
