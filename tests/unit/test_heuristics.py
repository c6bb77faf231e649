"""The heuristic plan policies: budgets met with the smallest constant delta, feasible motion."""

from __future__ import annotations

import numpy as np
import pytest

from agents.base import PlanPolicy
from agents.heuristics import (
    GreedyPolicy,
    StraightPolicy,
    greedy_trajectory,
    simulate_plan,
    smallest_constant_delta,
)
from coisac_env.plan import straight_line_trajectory
from coisac_env.scenario import get_scenario


def small(**kw):
    return get_scenario(
        "paper-1", num_slots=8, mi_min_bits=kw.pop("mi", 6.0), **{"codebook.q": 3, "codebook.l": 4}, **kw
    )


@pytest.mark.parametrize("power", ["optimized", "uniform"])
@pytest.mark.parametrize("cls", [StraightPolicy, GreedyPolicy])
def test_plans_meet_budget_and_are_feasible(cls, power):
    sc = small()
    policy = cls(power=power)
    assert isinstance(policy, PlanPolicy)
    plan = policy.plan(sc)
    ev = plan.evaluate()
    assert plan.scheme == policy.name
    assert ev.feasible, ev.violations
    assert ev.radar_mi >= sc.mi_min_bits
    assert np.all(plan.delta == plan.delta[0])


@pytest.mark.parametrize("power", ["optimized", "uniform"])
def test_delta_is_the_smallest_constant(power):
    sc = small()
    traj = straight_line_trajectory(sc)
    d = smallest_constant_delta(sc, traj, power)
    assert 0 < d < 1

    def mi(x):
        return simulate_plan(sc, traj, np.full(sc.num_slots, x), power).evaluate().radar_mi

    assert mi(d) >= sc.mi_min_bits
    assert mi(d * (1 - 1e-4)) < sc.mi_min_bits


def test_mi_grows_with_constant_delta():
    # With uniform powers P^s/delta, MI(delta) = delta * g(P/delta) is increasing: checked on a grid.
    sc = small()
    traj = straight_line_trajectory(sc)
    grid = np.linspace(0.01, 1.0, 40)
    vals = [simulate_plan(sc, traj, np.full(sc.num_slots, x), "uniform").evaluate().radar_mi for x in grid]
    assert np.all(np.diff(vals) > 0)


def test_budget_out_of_reach_gives_delta_one_and_a_violation():
    sc = small(mi=1e6)
    plan = StraightPolicy().plan(sc)
    assert np.all(plan.delta == 1.0)
    assert [v.constraint for v in plan.evaluate().violations] == ["radar_mi"]


def test_zero_budget_gives_zero_delta():
    plan = StraightPolicy().plan(small(mi=0.0))
    assert np.all(plan.delta == 0.0)


def test_greedy_detours_toward_distinct_bss_and_beats_straight():
    sc = get_scenario("paper-1", mi_min_bits=60.0, **{"codebook.q": 3, "codebook.l": 4})
    traj = greedy_trajectory(sc)
    # Every UAV passes right above a BS, each a different one.
    dist = np.linalg.norm(traj[:, :, None] - sc.bs_xy[None, None], axis=-1).min(axis=0)  # (K, M)
    nearest = dist.argmin(axis=1)
    assert len(set(nearest.tolist())) == sc.num_uavs
    assert np.all(dist.min(axis=1) < 1.0)
    greedy, straight = GreedyPolicy().plan(sc).evaluate(), StraightPolicy().plan(sc).evaluate()
    assert greedy.feasible and straight.feasible
    assert greedy.sum_rate > straight.sum_rate


def test_greedy_keeps_separation_when_uavs_share_a_bs():
    # Four UAVs, one BS between them: only one detours, the others keep clear.
    sc = get_scenario(
        "paper-1", num_slots=10, mi_min_bits=1.0, bs_positions_m=[[250.0, 0.0]],
        start_m=[[0, -90], [0, -30], [0, 30], [0, 90]], end_m=[[500, -90], [500, -30], [500, 30], [500, 90]],
        **{"codebook.q": 2, "codebook.l": 2},
    )  # fmt: skip
    ev = GreedyPolicy().plan(sc).evaluate()
    assert not [v for v in ev.violations if v.constraint in ("separation", "speed", "start", "end")]


def test_bad_power_mode():
    with pytest.raises(ValueError, match="power mode"):
        StraightPolicy(power="max").plan(small())


def test_plan_is_what_the_env_makes_of_the_same_motion_and_delta():
    import gymnasium as gym

    import coisac_env  # noqa: F401  (registers CoISAC-v0)

    sc = small()
    plan = GreedyPolicy().plan(sc)
    env = gym.make("CoISAC-v0", scenario=sc)
    env.reset(seed=0)
    for n in range(sc.num_slots):
        nxt = plan.trajectory[min(n + 1, sc.num_slots - 1)]
        env.step(env.unwrapped.action_for(nxt, plan.delta[n]))
    ep = env.unwrapped.episode_plan()
    np.testing.assert_allclose(ep.trajectory, plan.trajectory, atol=1e-6)
    assert ep.evaluate().sum_rate == pytest.approx(plan.evaluate().sum_rate, rel=1e-5)
