"""Algorithm 1 (the trajectory block), repaired: candidate repair, moves, history, solver faults."""

from __future__ import annotations

import functools

import cvxpy as cp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from coisac_env.allocation import optimize_comm_power
from coisac_env.errors import InputError
from coisac_env.physics import channel_gains, evaluate
from coisac_env.plan import straight_line_trajectory
from coisac_env.scenario import get_scenario
from coisac_env.trajectories import greedy_trajectory
from optimizer import solve as _solve
from optimizer.ao import AOOptions, _rescheduler
from optimizer.blocks.trajectory import TrajectoryOptions, kinematic_excess, repair_trajectory, trajectory_block
from optimizer.reallocate import reallocate
from optimizer.schemes import SCHEMES

# Algorithm 1 inside the paper's AO-SCA, without the global search (tests/integration/test_search.py)
solve = functools.partial(_solve, search="none")

SETTINGS = settings(max_examples=60, deadline=None, derandomize=True, database=None)
KINEMATIC = ("start", "end", "speed", "separation")


def _three_uavs():
    return get_scenario("paper-1", num_slots=10, codebook={"q": 3, "l": 4}, mi_min_bits=5.0)


def _close_pair():
    """Two UAVs side by side 22 m apart (D_min 20 m), flying in parallel at full speed."""
    return get_scenario(
        "paper-1",
        num_slots=8,
        duration_s=40.0,
        start_m=[[0.0, 0.0], [0.0, 22.0]],
        end_m=[[875.0, 0.0], [875.0, 22.0]],  # 7 legs of 125 m = V_max tau
        altitude_m=[80.0, 80.0],
        codebook={"q": 3, "l": 4},
    )


def _kinematic_violations(sc, traj):
    n, m, k = sc.num_slots, sc.num_bs, sc.num_uavs
    ev = evaluate(sc, traj, np.zeros(n), np.zeros((n, m, k)), np.zeros((n, m, sc.num_beams)))
    return [v for v in ev.violations if v.constraint in KINEMATIC]


@SETTINGS
@given(
    seed=st.integers(0, 2**32 - 1),
    which=st.sampled_from(["straight", "bs-visit", "close-pair"]),
    scale=st.sampled_from([0.5, 5.0, 40.0, 300.0]),
)
def test_repair_meets_every_kinematic_constraint_exactly(seed, which, scale):
    sc = _close_pair() if which == "close-pair" else _three_uavs()
    q_ref = greedy_trajectory(sc) if which == "bs-visit" else straight_line_trajectory(sc)
    assert not _kinematic_violations(sc, q_ref)
    rng = np.random.default_rng(seed)
    d = rng.normal(0.0, scale, q_ref.shape)
    if which == "close-pair":
        d[:, 0, 1] += scale  # push the pair together
        d[:, 1, 1] -= scale
    q = repair_trajectory(sc, q_ref, q_ref + d)
    # exact: no tolerance at all (the evaluator's 1e-6 relative slack is not used); the close pair's
    # straight legs are V_max tau itself, which rounding puts ~1e-13 m over: never above q_ref's own
    exc, ref = kinematic_excess(sc, q), kinematic_excess(sc, q_ref)
    assert exc["start"] <= 1e-12 and exc["end"] <= 1e-12, exc
    assert exc["speed"] <= ref["speed"] < 1e-12 and exc["separation"] == 0.0, (exc, ref)
    if which != "close-pair":
        assert exc["speed"] == 0.0
    assert not _kinematic_violations(sc, q)
    # the repaired move is the candidate's move scaled per (slot, UAV) by a factor in [0, 1]
    moved = q - q_ref
    d[0] = d[-1] = 0.0
    t = (moved * d).sum(-1) / np.maximum((d * d).sum(-1), 1e-300)
    np.testing.assert_allclose(moved, t[..., None] * d, atol=1e-9)
    assert np.all(t >= -1e-12) and np.all(t <= 1 + 1e-12)


def test_repair_keeps_a_feasible_candidate_and_pulls_back_only_what_breaks():
    sc = _three_uavs()
    q_ref = straight_line_trajectory(sc)
    d = np.zeros_like(q_ref)
    d[3, 0] = [0.0, 10.0]  # a small lateral move: the legs stay well below V_max tau
    np.testing.assert_allclose(repair_trajectory(sc, q_ref, q_ref + d), q_ref + d, rtol=0, atol=1e-12)
    # one slot pushed 500 m away: that slot is pulled back (to a leg of exactly V_max tau), the rest stays
    d[6, 1] = [0.0, 500.0]
    q = repair_trajectory(sc, q_ref, q_ref + d)
    np.testing.assert_allclose(q[3], q_ref[3] + d[3], rtol=0, atol=1e-12)
    legs = np.linalg.norm(np.diff(q[:, 1], axis=0), axis=-1)
    assert legs.max() == pytest.approx(sc.max_step_m, rel=1e-8) and legs.max() <= sc.max_step_m
    assert 0 < q[6, 1, 1] - q_ref[6, 1, 1] < 500.0


def _one_uav_far_from_its_bs():
    """K = 1, M = 1: the straight line passes 150 m from the BS, which the UAV can reach and hover over."""
    return get_scenario(
        "paper-1",
        num_slots=8,
        duration_s=40.0,  # V_max tau = 125 m, the straight legs are 71 m
        altitude_m=[80.0],
        bs_positions_m=[[250.0, 150.0]],
        start_m=[[0.0, 0.0]],
        end_m=[[500.0, 0.0]],
        codebook={"q": 3, "l": 4},
        mi_min_bits=2.0,
    )


def _reachable_distance_bound(sc):
    """Per slot, the smallest horizontal distance to the BS any feasible trajectory can have (disc geometry)."""
    n, step = sc.num_slots, sc.max_step_m
    v, a, b = sc.bs_xy[0], sc.start_xy[0], sc.end_xy[0]
    out = np.empty(n)
    # candidate points: the BS itself, or the boundary points of the two reachability discs toward it
    for slot in range(n):
        ra, rb = slot * step, (n - 1 - slot) * step
        cands = [v]
        for c, r in ((a, ra), (b, rb)):
            dist = np.linalg.norm(v - c)
            if dist > r:
                cands.append(c + (v - c) * r / dist)
        ok = [p for p in cands if np.linalg.norm(p - a) <= ra + 1e-9 and np.linalg.norm(p - b) <= rb + 1e-9]
        if not ok:  # the two discs' lens: its point nearest to v lies on both circles
            ang = np.linspace(0, 2 * np.pi, 20001)
            circ = a + ra * np.stack([np.cos(ang), np.sin(ang)], -1)
            ok = list(circ[np.linalg.norm(circ - b, axis=-1) <= rb + 1e-9])
        out[slot] = min(np.linalg.norm(np.asarray(p) - v) for p in ok)
    return out


def test_algorithm_1_moves_toward_the_bs_and_raises_the_rate():
    sc = _one_uav_far_from_its_bs()
    q0 = straight_line_trajectory(sc)
    a0 = reallocate(sc, q0)
    assert a0.ok and a0.evaluation.feasible
    res = _rescheduler(sc, SCHEMES["proposed"], AOOptions())
    step = trajectory_block(sc, q0, a0.delta, a0.comm_power, a0.sensing_power, reschedule=res)
    assert step.result.ok and step.moved_m
    ev = evaluate(sc, step.traj, step.delta, step.eta_c, step.eta_s)
    assert ev.feasible and ev.sum_rate > a0.sum_rate + 1.0
    d0 = np.linalg.norm(q0 - sc.bs_xy[0], axis=-1)[:, 0]
    d1 = np.linalg.norm(step.traj - sc.bs_xy[0], axis=-1)[:, 0]
    assert np.all(d1[1:-1] < d0[1:-1] - 1.0)  # every interior slot closer to the BS


def test_solve_from_straight_approaches_the_reachability_bound():
    """With one UAV and one BS the rate only falls with distance: the best trajectory hugs the BS.

    Independent reference: per slot the smallest reachable distance (discs of radius n V_max tau
    around the start and (N - 1 - n) V_max tau around the end), at the allocator's power
    (all P to the one UAV) and delta = 0: an upper bound on the sum rate.
    """
    sc = _one_uav_far_from_its_bs()
    res = solve(sc, "proposed", init=("straight",), max_iter=6)
    plan = res.plan
    ev = plan.evaluate()
    assert ev.feasible and res.start == "straight"
    straight = reallocate(sc, straight_line_trajectory(sc)).sum_rate
    dmin = _reachable_distance_bound(sc)
    pts = sc.bs_xy[0] + np.stack([dmin, np.zeros_like(dmin)], -1)  # any point at that distance
    _, rate = optimize_comm_power(channel_gains(pts[:, None, :], sc), sc.p_comm_max_w, sc.noise_uav_w)
    bound = float(rate.sum())
    assert straight < ev.sum_rate <= bound
    assert ev.sum_rate - straight >= 0.6 * (bound - straight), (straight, ev.sum_rate, bound)
    # the history says how far each accepted trajectory step moved, consistently with the plan
    steps = [s for rec in res.history[1:] for s in rec.blocks["trajectory"]["moved_m"]]
    assert steps and all(0 <= s["mean"] <= s["max"] <= sc.max_step_m * (1 + 1e-9) for s in steps)
    moved = np.linalg.norm(plan.trajectory - straight_line_trajectory(sc), axis=-1)
    assert moved.max() <= sum(s["max"] for s in steps) + 1e-9  # triangle inequality
    assert moved.max() > 50.0
    for rec in res.history[1:]:
        info = rec.blocks["trajectory"]
        assert info["accepted"] == bool(info["moved_m"])


def test_no_progress_when_every_solver_call_fails(monkeypatch):
    sc = _three_uavs()

    def fail(self, *args, **kwargs):
        raise cp.error.SolverError("solver down (test)")

    monkeypatch.setattr(cp.Problem, "solve", fail)
    res = solve(sc, "proposed", init=("straight",), max_iter=2)
    assert res.status == "no_progress"
    assert res.plan is not None and res.plan.evaluate().feasible  # the start, still a valid plan
    for rec in res.history[1:]:
        for name in ("comm_power", "sensing_power", "trajectory"):
            assert rec.blocks[name]["status"].startswith("solver_error"), rec.blocks[name]
        assert rec.blocks["trajectory"]["moved_m"] == [] and not rec.blocks["trajectory"]["accepted"]
    monkeypatch.undo()
    assert solve(sc, "proposed", init=("straight",), max_iter=1).status in ("converged", "max_iter")


def test_trajectory_options_validated():
    with pytest.raises(InputError, match="distance"):
        TrajectoryOptions(distance="nearest")
    with pytest.raises(InputError, match="mi_slack"):
        TrajectoryOptions(mi_slack=1.5)
    with pytest.raises(InputError, match="distance"):
        solve(_three_uavs(), "proposed", distance="bogus")


def test_uniform_power_schedule_is_the_smallest_common_scale_meeting_the_budget():
    from optimizer.reallocate import uniform_power_delta, uniform_power_sensing

    sc = _three_uavs()
    q = greedy_trajectory(sc)
    rng = np.random.default_rng(5)
    delta = rng.uniform(0.05, 0.4, sc.num_slots)
    target = 8.0
    d = uniform_power_delta(sc, q, delta, target, 50)
    n, m, k = sc.num_slots, sc.num_bs, sc.num_uavs

    def mi(dd):
        return evaluate(sc, q, dd, np.zeros((n, m, k)), uniform_power_sensing(sc, dd), check=False).radar_mi

    assert mi(d) >= target
    ratio = d / delta
    np.testing.assert_allclose(ratio[d < 1], ratio[d < 1][0], rtol=1e-12)  # one common factor
    assert mi(np.minimum(1.0, 0.999 * ratio[d < 1][0] * delta)) < target  # and the smallest one


def test_mi_price_matches_the_re_allocated_value_s_slope_in_the_budget():
    """lam from the slots' optimality conditions against a finite difference of the full schedule."""
    from optimizer.ao import _mi_pricer

    sc = _three_uavs()
    q = greedy_trajectory(sc)
    base = reallocate(sc, q, target_bits=sc.mi_min_bits)
    lam = _mi_pricer(sc, SCHEMES["proposed"])(q, base.comm_power, base.delta, base.sensing_power)
    step = 0.05 * sc.mi_min_bits
    lo = reallocate(sc, q, base.comm_power, target_bits=sc.mi_min_bits - step).evaluation.sum_rate
    hi = reallocate(sc, q, base.comm_power, target_bits=sc.mi_min_bits + step).evaluation.sum_rate
    slope = (lo - hi) / (2 * step)  # rate given up per extra bit of MI
    assert lam > 0 and slope > 0
    assert lam == pytest.approx(slope, rel=0.25)
