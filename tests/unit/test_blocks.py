"""Each convex block on small instances against an independent solve."""

import numpy as np
import pytest
from scipy.optimize import linprog, minimize

from coisac_env.allocation import optimize_comm_power
from coisac_env.physics import (
    best_server_mask,
    channel_gains,
    comm_sinr,
    evaluate,
    sensing_coefficients,
    sensing_sinr,
    slot_mi,
    slot_rates,
)
from coisac_env.plan import straight_line_trajectory
from coisac_env.scenario import get_scenario
from coisac_env.trajectories import greedy_trajectory
from optimizer.blocks.comm_power import CommPowerBlock, rate_surrogate
from optimizer.blocks.sensing_power import mi_surrogate, solve_sensing_power
from optimizer.blocks.time_division import knapsack_delta, solve_delta, uniform_delta


def _small(m_bs: int, n_slots: int = 2):
    bs = [(150.0, 250.0), (350.0, 100.0)][:m_bs]
    return get_scenario(
        "paper-1",
        num_slots=n_slots,
        duration_s=40.0,
        bs_positions_m=bs,
        start_m=[[100.0, 120.0], [300.0, 160.0]],
        end_m=[[110.0, 130.0], [310.0, 170.0]],
        altitude_m=[80.0, 90.0],
        codebook={"q": 3, "l": 4},
    )


def _rate(sc, traj, delta, eta):
    return float(slot_rates(comm_sinr(channel_gains(traj, sc), eta, sc.noise_uav_w), delta).sum())


@pytest.mark.parametrize("allocator_start", [False, True])
@pytest.mark.parametrize("m_bs", [1, 2])
def test_comm_sca_fixed_point_against_scipy(m_bs, allocator_start):
    sc = _small(m_bs, n_slots=2)
    traj = straight_line_trajectory(sc)
    delta = np.array([0.2, 1.0])  # slot 1 carries no rate: the instance is slot 0 alone
    k, p = sc.num_uavs, sc.p_comm_max_w
    block = CommPowerBlock(sc, max_sca=30, tol=1e-9, allocator_start=allocator_start)
    eta, res = block.solve(traj, delta, np.full((2, m_bs, k), p / k))
    assert res.ok
    sca = _rate(sc, traj[:1], delta[:1], eta[:1])
    traj, delta = traj[:1], delta[:1]
    # independent: multistart SLSQP on the true (non-convex) rate, plus a grid for one BS
    best = -np.inf

    def neg(x):
        return -_rate(sc, traj, delta, x.reshape(1, m_bs, k) * p)

    cons = [{"type": "ineq", "fun": (lambda x, mm=mm: 1.0 - x.reshape(m_bs, k)[mm].sum())} for mm in range(m_bs)]
    rng = np.random.default_rng(0)
    for _ in range(20):
        x0 = rng.dirichlet(np.ones(k + 1), size=m_bs)[:, :k].ravel()
        out = minimize(neg, x0, bounds=[(0, 1)] * (m_bs * k), constraints=cons, method="SLSQP")
        best = max(best, -out.fun)
    if m_bs == 1:
        grid = np.linspace(0, 1, 201)
        a, b = np.meshgrid(grid, grid, indexing="ij")
        ok = a + b <= 1 + 1e-12
        vals = [_rate(sc, traj, delta, np.array([[[x, y]]]) * p) for x, y in zip(a[ok], b[ok], strict=True)]
        best = max(best, max(vals))
    assert sca >= best * (1 - 1e-3)
    assert np.all(eta.sum(axis=-1) <= p * (1 + 1e-9))


@pytest.mark.parametrize("traj_kind", ["straight", "bs-visit", "random"])
def test_comm_block_at_least_the_env_allocator(traj_kind):
    sc = get_scenario("paper-1", num_slots=8, codebook={"q": 3, "l": 4}, mi_min_bits=5.0)
    n, m, k, p = sc.num_slots, sc.num_bs, sc.num_uavs, sc.p_comm_max_w
    rng = np.random.default_rng(7)
    traj = {"straight": straight_line_trajectory(sc), "bs-visit": greedy_trajectory(sc)}.get(traj_kind)
    if traj is None:
        traj = straight_line_trajectory(sc) + rng.normal(0, 30, (n, k, 2))
    delta = rng.uniform(0, 0.6, n)
    gains = channel_gains(traj, sc)
    eta_a, val_a = optimize_comm_power(gains, p, sc.noise_uav_w)
    alloc = float(((1 - delta) * val_a).sum())
    assert _rate(sc, traj, delta, eta_a) == pytest.approx(alloc, rel=1e-9)
    uniform = np.full((n, m, k), p / k)
    eta, res = CommPowerBlock(sc).solve(traj, delta, uniform)
    assert res.ok
    out = _rate(sc, traj, delta, eta)
    assert out >= alloc * (1 - 1e-9)
    assert out >= _rate(sc, traj, delta, uniform) * (1 - 1e-9)
    assert np.all(eta >= 0) and np.all(eta.sum(axis=-1) <= p * (1 + 1e-9))
    # without the allocator start: never below its own start, and not above the combined block
    eta_u, _ = CommPowerBlock(sc, allocator_start=False).solve(traj, delta, uniform)
    assert _rate(sc, traj, delta, eta_u) >= _rate(sc, traj, delta, uniform) * (1 - 1e-9)
    # with a best-server mask the start is masked: powers stay on serving links, never below eta0
    mask = best_server_mask(gains)
    eta0 = np.where(mask, p, 0.0)
    eta_m, _ = CommPowerBlock(sc).solve(traj, delta, eta0, mask)
    assert np.all(eta_m[~mask] == 0.0)
    assert _rate(sc, traj, delta, eta_m) >= _rate(sc, traj, delta, eta0) * (1 - 1e-9)


def test_rate_surrogate_tight_value_and_gradient():
    sc = _small(2, n_slots=2)
    traj = straight_line_trajectory(sc)
    delta = np.array([0.3, 0.6])
    gn = channel_gains(traj, sc) * sc.p_comm_max_w / sc.noise_uav_w
    rng = np.random.default_rng(3)
    x0 = rng.uniform(0.1, 0.5, (2, 2, 2))
    w = 1 - delta

    def true(x):
        return _rate(sc, traj, delta, x * sc.p_comm_max_w)

    assert rate_surrogate(gn, x0, x0, w).sum() == pytest.approx(true(x0), rel=1e-12)
    h = 1e-6
    for idx in np.ndindex(x0.shape):
        e = np.zeros_like(x0)
        e[idx] = h
        g_true = (true(x0 + e) - true(x0 - e)) / (2 * h)
        g_sur = (rate_surrogate(gn, x0 + e, x0, w).sum() - rate_surrogate(gn, x0 - e, x0, w).sum()) / (2 * h)
        assert g_sur == pytest.approx(g_true, rel=1e-5, abs=1e-6)
    # a global minorant
    for _ in range(5):
        x = rng.uniform(0, 0.5, x0.shape)
        assert rate_surrogate(gn, x, x0, w).sum() <= true(x) + 1e-9


def test_mi_surrogate_tight_value_gradient_and_lower_bound():
    sc = _small(2, n_slots=2)
    traj = straight_line_trajectory(sc)
    coef = sensing_coefficients(traj, sc)
    delta = np.array([0.3, 0.6])
    rng = np.random.default_rng(4)
    x0 = rng.uniform(1, 20, (2, 2, sc.num_beams))

    def true(x):
        return float(slot_mi(sensing_sinr(coef, x), delta).sum())

    assert mi_surrogate(coef, x0, x0, delta, 10.0) == pytest.approx(true(x0), rel=1e-12)
    h = 1e-5
    for idx in [(0, 0, 0), (0, 1, 5), (1, 0, 11), (1, 1, 3)]:
        e = np.zeros_like(x0)
        e[idx] = h
        g_true = (true(x0 + e) - true(x0 - e)) / (2 * h)
        g_sur = (mi_surrogate(coef, x0 + e, x0, delta, 10.0) - mi_surrogate(coef, x0 - e, x0, delta, 10.0)) / (2 * h)
        assert g_sur == pytest.approx(g_true, rel=1e-5, abs=1e-9)
    for _ in range(5):
        x = rng.uniform(0, 40, x0.shape)
        assert mi_surrogate(coef, x, x0, delta, 10.0) <= true(x) + 1e-9


def test_sensing_block_meets_true_budget():
    sc = _small(2, n_slots=3)
    traj = straight_line_trajectory(sc)
    delta = np.array([0.2, 0.5, 0.0])
    eta0 = np.full((3, 2, sc.num_beams), sc.p_sense_max_w)
    comm = np.ones((3, 2, 2))
    base = evaluate(sc, traj, delta, comm, eta0, check=False).radar_mi
    for objective in ("max_mi", "min_power"):
        eta, res = solve_sensing_power(sc, traj, delta, eta0, 0.8 * base, objective=objective)
        ev = evaluate(sc, traj, delta, comm, eta)
        assert ev.radar_mi >= 0.8 * base * (1 - 1e-9)
        assert not [v for v in ev.violations if v.constraint == "sensing_energy"]
        if objective == "max_mi" and res.ok:
            assert ev.radar_mi >= base * (1 - 1e-6)


@pytest.mark.parametrize("seed", range(8))
def test_delta_knapsack_against_linprog(seed):
    rng = np.random.default_rng(seed)
    n = 12
    r = rng.uniform(0, 20, n)
    c = rng.uniform(0, 5, n) * (rng.uniform(size=n) > 0.2)
    u = rng.uniform(0.2, 1, n)
    target = rng.uniform(0.1, 0.9) * float(c @ u)
    delta, ok = knapsack_delta(r, c, u, target)
    assert ok
    lp = linprog(r, A_ub=-c[None, :], b_ub=[-target], bounds=list(zip(np.zeros(n), u, strict=True)), method="highs")
    assert lp.status == 0
    assert r @ delta == pytest.approx(lp.fun, rel=1e-9, abs=1e-9)
    assert c @ delta >= target * (1 - 1e-12)
    assert np.all((delta >= 0) & (delta <= u + 1e-15))
    # infeasible when the caps cannot reach the budget
    assert not knapsack_delta(r, c, u, 1.01 * float(c @ u))[1]


def test_delta_fractional_knapsack_closed_form_by_hand():
    r = np.array([4.0, 1.0, 3.0])
    c = np.array([2.0, 1.0, 1.0])
    u = np.array([1.0, 1.0, 1.0])
    # ratios r/c = 2, 1, 3: fill slot 1 fully (1 bit), then slot 0 needs 0.5 bit -> delta 0.25
    delta, ok = knapsack_delta(r, c, u, 1.5)
    assert ok
    np.testing.assert_allclose(delta, [0.25, 1.0, 0.0])
    d, ok = uniform_delta(c, u, 2.0)
    assert ok and np.allclose(d, 0.5)


def test_solve_delta_meets_true_mi():
    sc = _small(2, n_slots=4)
    traj = straight_line_trajectory(sc)
    comm = np.full((4, 2, 2), 5.0)
    eta_s = np.full((4, 2, sc.num_beams), sc.p_sense_max_w)
    full = evaluate(sc, traj, np.ones(4), comm, eta_s, check=False).radar_mi
    for uniform in (False, True):
        delta, res = solve_delta(sc, traj, comm, eta_s, 0.5 * full, uniform=uniform)
        ev = evaluate(sc, traj, delta, comm, eta_s)
        assert res.ok and ev.radar_mi == pytest.approx(0.5 * full, rel=1e-9)
        if uniform:
            assert np.ptp(delta) == 0.0
