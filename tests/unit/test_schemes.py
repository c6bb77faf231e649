"""Schemes as objects: the registry, what each scheme runs and fixes, and a scheme added in one file."""

from __future__ import annotations

import numpy as np
import pytest

from agents.registry import OPTIMIZER_SCHEMES
from coisac_env.errors import InputError
from coisac_env.physics import evaluate
from coisac_env.scenario import get_scenario
from coisac_env.trajectories import NAMED_TRAJECTORIES, greedy_trajectory, named_trajectory, straight_line_trajectory
from optimizer import solve
from optimizer.reallocate import reallocate
from optimizer.schemes import PAPER_SCHEMES, SCHEMES, SchemeConfig, register_scheme

SMALL = {"num_slots": 8, "codebook": {"q": 3, "l": 4}, "mi_min_bits": 5.0}


def test_registry_holds_the_paper_schemes_first_then_ours():
    assert tuple(SCHEMES)[: len(PAPER_SCHEMES)] == PAPER_SCHEMES
    assert "bs-hover" in SCHEMES
    # every scheme is a policy label of compare/benchmark (aosca is the proposed one)
    assert sorted(OPTIMIZER_SCHEMES.values()) == sorted(SCHEMES)


def test_blocks_and_fixed_variables_follow_the_paper_table():
    assert SCHEMES["proposed"].blocks() == ("comm power", "sensing power + time division", "trajectory")
    assert SCHEMES["proposed"].fixed() == ()
    assert SCHEMES["static"].fixed() == ("trajectory (straight)",)
    assert "trajectory" not in SCHEMES["static"].blocks()
    up = SCHEMES["uniform-power"]
    assert up.blocks() == ("time division (LP)", "trajectory")
    assert up.fixed() == ("comm power = P^c_max / K", "sensing power uniform over the beams")
    assert SCHEMES["uniform-time"].fixed() == ("one delta for all slots",)
    assert SCHEMES["best-server"].fixed() == ("each UAV served by its strongest BS only",)
    assert SCHEMES["bs-hover"].fixed() == ("trajectory (bs-visit)",)


@pytest.mark.parametrize(
    "cfg, field",
    [
        (SchemeConfig("proposed"), "already registered"),
        (SchemeConfig("Bad Name"), "scheme name"),
        (SchemeConfig("zig", optimize_trajectory=False, fixed_trajectory="zigzag"), "fixed_trajectory"),
    ],
)
def test_register_rejects_bad_schemes(cfg, field):
    before = dict(SCHEMES)
    with pytest.raises(InputError, match=field):
        register_scheme(cfg)
    assert SCHEMES == before
    with pytest.raises(InputError, match="SchemeConfig"):
        register_scheme({"name": "x"})  # type: ignore[arg-type]


def test_named_trajectories():
    sc = get_scenario("paper-1", **SMALL)
    assert set(NAMED_TRAJECTORIES) == {"straight", "bs-visit"}
    np.testing.assert_array_equal(named_trajectory(sc, "straight"), straight_line_trajectory(sc))
    np.testing.assert_array_equal(named_trajectory(sc, "bs-visit"), greedy_trajectory(sc))
    with pytest.raises(InputError, match="trajectory: expected one of straight, bs-visit, got 'zigzag'"):
        named_trajectory(sc, "zigzag")


def test_bs_hover_flies_the_bs_visit_path_and_optimizes_the_rest():
    sc = get_scenario("paper-1", **SMALL)
    res = solve(sc, "bs-hover", max_iter=3)
    plan = res.plan
    assert plan.scheme == "bs-hover"
    np.testing.assert_array_equal(plan.trajectory, greedy_trajectory(sc))
    ev = evaluate(sc, plan.trajectory, plan.delta, plan.comm_power, plan.sensing_power)
    assert ev.feasible and ev.radar_mi >= sc.mi_min_bits
    # AO-SCA improves on the one-shot re-allocation of the same path (the allocators' powers,
    # the smallest feasible delta) and never on the path itself
    one_shot = reallocate(sc, greedy_trajectory(sc))
    assert one_shot.ok and ev.sum_rate >= one_shot.sum_rate * (1 - 1e-9)
    # the search does not run for a fixed path: the levels agree
    fast = solve(sc, "bs-hover", max_iter=3, search="fast").plan
    assert fast.evaluate().sum_rate == pytest.approx(ev.sum_rate, rel=1e-12)


def test_schemes_command_lists_every_scheme(capsys):
    from coisac_env.cli import main

    assert main(["schemes"]) == 0
    out = capsys.readouterr().out
    for name, cfg in SCHEMES.items():
        assert f"{name}" in out and cfg.description in out
    assert "fixes: trajectory (bs-visit)" in out


@pytest.fixture
def counting_scheme():
    """A scheme with its own re-allocation rule (the shared one, counted per caller), unregistered after."""
    from optimizer.reallocate import scheme_reallocation

    calls = []

    def rule(sc, cfg, traj, comm_power, delta, sensing_power, target, fast, sensing_time):
        import inspect

        calls.append(inspect.stack()[2].function)  # who called scheme_reallocation
        return scheme_reallocation(sc, SCHEMES["proposed"], traj, comm_power, delta, sensing_power, target, fast)

    cfg = register_scheme(SchemeConfig("counted", reallocation=rule, description="test only"))
    yield cfg, calls
    SCHEMES.pop("counted")


def test_a_scheme_s_own_reallocation_rule_serves_the_ao_the_search_and_reallocate(counting_scheme, monkeypatch):
    cfg, calls = counting_scheme
    assert "its own re-allocation rule" in cfg.fixed()
    sc = get_scenario("paper-1", **SMALL)
    a = reallocate(sc, greedy_trajectory(sc), scheme=cfg)
    assert calls == ["reallocate"] and a.ok
    # a rule defined in a function (not picklable) works with the search in its forked process
    assert solve(sc, "counted", max_iter=2, search="fast").plan.scheme == "counted"
    monkeypatch.setenv("COISAC_SEARCH_PROCESS", "0")  # the search here, so its calls are counted
    calls.clear()
    res = solve(sc, "counted", max_iter=2, search="fast")
    assert res.plan.scheme == "counted"
    assert "run" in calls  # the AO's trajectory acceptance (optimizer.ao._rescheduler)
    assert calls.count("reallocate") > 1  # the global search judges trajectories by reallocate
    with pytest.raises(InputError, match="reallocation: expected a function"):
        register_scheme(SchemeConfig("bad-rule", reallocation=3))  # type: ignore[arg-type]


def test_best_server_reallocation_moves_each_uav_s_power_to_its_new_server():
    from coisac_env.physics.comm import best_server_mask, channel_gains
    from optimizer.reallocate import allocator_comm_power, best_server_powers, scheme_comm_power

    sc = get_scenario("paper-1", **SMALL)
    cfg = SCHEMES["best-server"]
    old, new = straight_line_trajectory(sc), greedy_trajectory(sc)
    rng = np.random.default_rng(3)
    eta_old = best_server_powers(sc, old) * rng.uniform(0.2, 1.0, (sc.num_slots, sc.num_bs, sc.num_uavs))
    gains = channel_gains(new, sc)
    mask = best_server_mask(gains)
    got = allocator_comm_power(sc, new, eta_old, cfg)
    assert np.all(got[~mask] == 0.0)
    assert got.sum(axis=-1).max() <= sc.p_comm_max_w * (1 + 1e-12)  # no BS above P^c_max
    # brute force: each UAV's old total on its new server, each BS scaled down to P^c_max
    want = np.zeros_like(got)
    for n in range(sc.num_slots):
        for k in range(sc.num_uavs):
            want[n, np.argmax(mask[n, :, k]), k] = eta_old[n, :, k].sum()
        for m in range(sc.num_bs):
            want[n, m] *= min(1.0, sc.p_comm_max_w / max(want[n, m].sum(), 1e-300))
    np.testing.assert_allclose(got, want, rtol=1e-12)
    # without current powers: the allocator on the serving links
    np.testing.assert_array_equal(allocator_comm_power(sc, new, None, cfg), scheme_comm_power(sc, cfg, gains))


def test_uniform_power_reallocation_rescales_the_current_delta_or_finds_one_common_delta():
    from optimizer.reallocate import scheme_reallocation, uniform_power_delta, uniform_power_sensing

    sc = get_scenario("paper-1", **SMALL)
    cfg = SCHEMES["uniform-power"]
    q = greedy_trajectory(sc)
    eta_c = np.full((sc.num_slots, sc.num_bs, sc.num_uavs), sc.p_comm_max_w / sc.num_uavs)
    target = sc.mi_min_bits
    for shape in (np.random.default_rng(0).uniform(0.05, 0.6, sc.num_slots), None):
        d, ec, es, ok = scheme_reallocation(sc, cfg, q, eta_c, shape, None, target)
        assert ok
        np.testing.assert_array_equal(ec, eta_c)
        np.testing.assert_array_equal(d, uniform_power_delta(sc, q, shape, target, 45))
        np.testing.assert_array_equal(es, uniform_power_sensing(sc, d))
        assert evaluate(sc, q, d, ec, es).radar_mi >= target
        if shape is None:
            assert np.ptp(d) == 0.0
