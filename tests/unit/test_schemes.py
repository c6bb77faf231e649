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
