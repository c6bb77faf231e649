"""The joint time-division + sensing-power block against the delta LP and a brute-force grid."""

import numpy as np
import pytest

from coisac_env.allocation import optimize_sensing_power
from coisac_env.physics import evaluate, sensing_coefficients
from coisac_env.plan import straight_line_trajectory
from coisac_env.scenario import get_scenario
from coisac_env.trajectories import greedy_trajectory
from optimizer import solve
from optimizer.blocks.sensing_time import SlotMI, rate_coefficients, solve_sensing_time
from optimizer.blocks.time_division import solve_delta


def _paper_small(n_slots: int = 8):
    return get_scenario("paper-1", num_slots=n_slots, codebook={"q": 3, "l": 4}, mi_min_bits=5.0)


def _tiny(m_bs: int, n_slots: int):
    bs = [(150.0, 250.0), (350.0, 100.0)][:m_bs]
    return get_scenario(
        "paper-1",
        num_slots=n_slots,
        duration_s=40.0,
        bs_positions_m=bs,
        start_m=[[100.0, 120.0], [300.0, 160.0]],
        end_m=[[130.0, 150.0], [330.0, 190.0]],
        altitude_m=[80.0, 90.0],
        codebook={"q": 3, "l": 4},
    )


def _state(sc, kind: str, d0: float):
    traj = straight_line_trajectory(sc) if kind == "straight" else greedy_trajectory(sc)
    n, m, k = sc.num_slots, sc.num_bs, sc.num_uavs
    eta_c = np.full((n, m, k), sc.p_comm_max_w / k)
    delta = np.full(n, d0)
    eta_s = optimize_sensing_power(sensing_coefficients(traj, sc), delta, sc)[0]
    return traj, delta, eta_c, eta_s


def _ok(ev) -> bool:
    """Feasible up to the scenario's own MI budget (the tests set their own targets)."""
    return not [v for v in ev.violations if v.constraint != "radar_mi"]


def _max_mi(sc, traj, eta_s=None):
    f = SlotMI(sc, traj, eta_s)
    return float(f(np.ones((1, sc.num_slots)))[0].sum())


@pytest.mark.parametrize("kind", ["straight", "greedy"])
@pytest.mark.parametrize("d0", [0.3, 0.8])
def test_at_least_the_delta_lp_and_meets_the_budget(kind, d0):
    sc = _paper_small(8)
    traj, delta, eta_c, eta_s = _state(sc, kind, d0)
    target = 0.5 * evaluate(sc, traj, delta, eta_c, eta_s, check=False).radar_mi
    d_lp, res_lp = solve_delta(sc, traj, eta_c, eta_s, target)
    assert res_lp.ok
    d, eta, res = solve_sensing_time(sc, traj, eta_c, eta_s, target)
    assert res.ok and res.status == "lagrangian"
    assert res.value >= res_lp.value - 1e-9 * abs(res_lp.value)
    ev = evaluate(sc, traj, d, eta_c, eta)
    assert _ok(ev), ev.violations
    assert ev.radar_mi >= target * (1 - 1e-12)
    assert ev.sum_rate == pytest.approx(res.value, rel=1e-12)
    # the budget is met tightly (the bisection closes on it)
    assert ev.radar_mi <= target * 1.01


def test_without_current_powers_and_infeasible_budget():
    sc = _paper_small(6)
    traj, _, eta_c, _ = _state(sc, "straight", 0.5)
    full = _max_mi(sc, traj)
    d, eta, res = solve_sensing_time(sc, traj, eta_c, None, 0.4 * full)
    assert res.ok
    ev = evaluate(sc, traj, d, eta_c, eta)
    assert _ok(ev) and ev.radar_mi >= 0.4 * full * (1 - 1e-12)
    d, eta, res = solve_sensing_time(sc, traj, eta_c, None, 1.5 * full)
    assert not res.ok and res.status == "infeasible"


def _brute(sc, traj, eta_c, eta_s, target, points):
    r = rate_coefficients(sc, traj, eta_c)
    f = SlotMI(sc, traj, eta_s)
    grid = np.linspace(0.0, 1.0, points)
    mi = f(np.broadcast_to(grid[:, None], (points, sc.num_slots)))[0]  # (G, N)
    n = sc.num_slots
    tot_mi = np.zeros((points,) * n)
    tot_rate = np.zeros((points,) * n)
    for i in range(n):
        shape = [1] * n
        shape[i] = points
        tot_mi = tot_mi + mi[:, i].reshape(shape)
        tot_rate = tot_rate + ((1.0 - grid) * r[i]).reshape(shape)
    ok = tot_mi >= target
    assert ok.any()
    return float(tot_rate[ok].max()), float(r.max())


@pytest.mark.parametrize(("m_bs", "n_slots", "points"), [(1, 2, 801), (2, 2, 801), (2, 3, 141)])
@pytest.mark.parametrize("frac", [0.25, 0.6])
def test_against_brute_force_grid(m_bs, n_slots, points, frac):
    sc = _tiny(m_bs, n_slots)
    traj, delta, eta_c, eta_s = _state(sc, "straight", 0.5)
    target = frac * _max_mi(sc, traj, eta_s)
    d, eta, res = solve_sensing_time(sc, traj, eta_c, eta_s, target)
    assert res.ok
    best, r_max = _brute(sc, traj, eta_c, eta_s, target, points)
    step = 1.0 / (points - 1)
    # the grid optimum is within one step per slot of the true one, both ways
    assert res.value >= best - 1e-3 * best
    assert res.value <= best + n_slots * step * r_max
    ev = evaluate(sc, traj, d, eta_c, eta)
    assert _ok(ev) and ev.radar_mi >= target * (1 - 1e-12)


def test_uniform_variant_is_the_smallest_common_delta():
    sc = _paper_small(6)
    traj, delta, eta_c, eta_s = _state(sc, "greedy", 0.5)
    target = 0.3 * _max_mi(sc, traj, eta_s)
    d, eta, res = solve_sensing_time(sc, traj, eta_c, eta_s, target, uniform=True)
    assert res.ok and res.status == "uniform"
    assert np.ptp(d) == 0.0
    ev = evaluate(sc, traj, d, eta_c, eta)
    assert _ok(ev) and ev.radar_mi >= target * (1 - 1e-12)
    f = SlotMI(sc, traj, eta_s)
    grid = np.linspace(0.0, 1.0, 201)
    tot = f(np.broadcast_to(grid[:, None], (201, sc.num_slots)))[0].sum(axis=1)
    smallest = grid[np.argmax(tot >= target)]
    assert d[0] <= smallest + 1e-9
    assert d[0] >= smallest - 1.0 / 200 - 1e-9


def test_refinement_never_worse_than_the_grid():
    """The grid-only (no ternary refinement) solution is never better than the refined one."""
    sc = _tiny(2, 2)
    traj, delta, eta_c, eta_s = _state(sc, "straight", 0.5)
    target = 0.4 * _max_mi(sc, traj, eta_s)
    _, _, coarse = solve_sensing_time(sc, traj, eta_c, eta_s, target, refine=0)
    _, _, fine = solve_sensing_time(sc, traj, eta_c, eta_s, target)
    assert coarse.ok and fine.ok
    assert fine.value >= coarse.value - 1e-6 * abs(coarse.value)


@pytest.mark.parametrize("scheme", ["proposed", "uniform-time"])
def test_ao_option_switches_the_block(scheme):
    sc = _paper_small(6)
    on = solve(sc, scheme, max_iter=2, init=("straight",), search="none")
    off = solve(sc, scheme, max_iter=2, init=("straight",), sensing_time=False, search="none")
    assert "sensing_time" in on.history[1].blocks
    assert "sensing_time" not in off.history[1].blocks
    for res in (on, off):
        ev = evaluate(sc, res.plan.trajectory, res.plan.delta, res.plan.comm_power, res.plan.sensing_power)
        assert ev.feasible and ev.radar_mi >= sc.mi_min_bits
        objs = [rec.objective for rec in res.history]
        assert all(b >= a for a, b in zip(objs, objs[1:], strict=False))
