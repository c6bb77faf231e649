"""The sum-rate upper bound (optimizer/bound.py): its pieces against independent references, a
closed form, and the bound against every feasible plan we can build (Hypothesis)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from conftest import make_random_scenario
from hypothesis import given, settings
from hypothesis import strategies as st

from coisac_env.allocation import optimize_comm_power, optimize_sensing_power
from coisac_env.cli import main
from coisac_env.errors import InputError
from coisac_env.physics import (
    beam_gains,
    channel_gains,
    direction_cosines,
    evaluate,
    fejer,
    radar_gains,
    sensing_coefficients,
)
from coisac_env.physics.geometry import codebook_cosines
from coisac_env.plan import straight_line_trajectory
from coisac_env.scenario import Scenario, get_scenario
from coisac_env.trajectories import greedy_trajectory
from optimizer import solve, upper_bound
from optimizer.bound import (
    _cosine_range,
    _dp,
    _Grid,
    _nearest_sq,
    _stencil,
    _water_fill_rows,
    certified_gap,
    comm_dual_value,
    fejer_interval_max,
)

SETTINGS = settings(max_examples=12, deadline=None, derandomize=True, database=None)


# --- pieces --------------------------------------------------------------------------------


def test_fejer_interval_max_bounds_the_kernel_on_dense_samples():
    rng = np.random.default_rng(0)
    for n in (1, 2, 5, 8):
        for u in (np.pi, 2 * np.pi, 0.7 * np.pi):
            lo = rng.uniform(-2.5, 2.5, 400)
            hi = lo + rng.uniform(0.0, 0.4, 400) * rng.choice([0.0, 0.01, 1.0], 400)
            bound = fejer_interval_max(lo, hi, n, u)
            xs = lo[:, None] + (hi - lo)[:, None] * np.linspace(0.0, 1.0, 801)
            true_max = fejer(xs, n, u).max(axis=1)
            assert np.all(bound >= true_max * (1 - 1e-9) - 1e-12)
            assert np.all(bound <= n * n * (1 + 1e-12))
            # a point interval: the bound is the kernel's value (up to rounding)
            pts = fejer_interval_max(lo, lo, n, u)
            np.testing.assert_allclose(pts, fejer(lo, n, u), rtol=1e-7, atol=1e-9)


def test_cell_bounds_dominate_the_physics_at_points_inside_the_cell():
    """x_mk and the per-UAV radar terms beta^s_mm S_mkb^2 at random points of random cells are
    below the bound's cell maxima (the physics' own beam_gains, channel_gains, radar_gains)."""
    rng = np.random.default_rng(1)
    sc = get_scenario("paper-1")
    alt = float(sc.altitudes[0])
    size = rng.choice([0.5, 5.0, 20.0], 60)
    x0 = rng.uniform(-50, 550, 60)
    y0 = rng.uniform(-250, 350, 60)
    x0[:3], y0[:3] = sc.bs_xy[:, 0] - size[:3] / 2, sc.bs_xy[:, 1] - size[:3] / 2  # cells over a BS
    x1, y1 = x0 + size, y0 + size
    plo, phi_hi, olo, ohi = _cosine_range(x0, x1, y0, y1, sc.bs_xy, alt)
    arr = sc.array
    u = 2 * np.pi * arr.spacing_wavelengths
    pb, ob = codebook_cosines(sc)
    s_max = (
        fejer_interval_max(plo[..., None] - pb, phi_hi[..., None] - pb, arr.nx, u)
        * fejer_interval_max(olo[..., None] - ob, ohi[..., None] - ob, arr.ny, u)
        / arr.num_elements
    )  # (C, M, B)
    dmin = np.sqrt(_nearest_sq(x0, x1, y0, y1, sc.bs_xy) + alt**2)
    mono_max = sc.radar_ref_gain / dmin**4
    one = sc.with_overrides(start_m=[[0.0, 0.0]], end_m=[[0.0, 0.0]], altitude_m=[alt])
    for _ in range(20):
        pts = np.column_stack([rng.uniform(x0, x1), rng.uniform(y0, y1)])  # (C, 2)
        traj = pts[:, None, :]  # (N=C, K=1, 2)
        phi, om, dist = direction_cosines(traj, sc.bs_xy, one.altitudes)
        assert np.all(phi[..., 0] >= plo - 1e-12) and np.all(phi[..., 0] <= phi_hi + 1e-12)
        assert np.all(om[..., 0] >= olo - 1e-12) and np.all(om[..., 0] <= ohi + 1e-12)
        s = beam_gains(phi, om, one)[:, :, 0, :]  # (C, M, B)
        assert np.all(s <= s_max * (1 + 1e-9) + 1e-12)
        desired = channel_gains(traj, one)[:, :, 0, 0]  # (C, M) beta Np
        assert np.all(desired <= one.beta0 / dmin**2 * arr.num_elements * (1 + 1e-12))
        rg = radar_gains(dist, sc.radar_ref_gain)  # (C, J, M, 1)
        mono = np.diagonal(rg[..., 0], axis1=1, axis2=2)
        assert np.all(mono <= mono_max * (1 + 1e-12))
        # and the physics' sensing signal term of one UAV is beta^s_mm S^2 with these factors
        coef = sensing_coefficients(traj, one)
        np.testing.assert_allclose(coef.signal, mono[..., None] * s**2, rtol=1e-9, atol=1e-30)


def _reference_water_fill(g: np.ndarray, p: float) -> float:
    """sum_b log2(1 + g_b max(nu - 1/g_b, 0)) with the level found by bisection."""
    lo, hi = 0.0, p + float(np.max(1.0 / g))
    for _ in range(200):
        nu = 0.5 * (lo + hi)
        if np.maximum(nu - 1.0 / g, 0.0).sum() > p:
            hi = nu
        else:
            lo = nu
    q = np.maximum(lo - 1.0 / g, 0.0)
    return float(np.log2(1.0 + g * q).sum())


def test_water_filling_matches_a_bisection_reference():
    rng = np.random.default_rng(2)
    # rows whose beam gains are all equal to `mono * (F F / Np)^2` for a point cell at a known direction
    sc = get_scenario("paper-1")
    bx, mx = np.unique(codebook_cosines(sc)[0], return_inverse=True)
    by, my = np.unique(codebook_cosines(sc)[1], return_inverse=True)
    arr = sc.array
    for _ in range(10):
        phi, om = rng.uniform(-0.7, 0.7, 2)
        lo_hi = np.array([[phi, phi, om, om]])
        mono = np.array([10.0 ** rng.uniform(-2, 4)])
        budgets = np.sort(10.0 ** rng.uniform(-2, 6, 5))
        val, lev = np.empty((1, 5)), np.empty((1, 5))
        _water_fill_rows(lo_hi, bx, by, mx.astype(np.intp), my.astype(np.intp), mono, arr.nx, arr.ny,
                         np.pi * arr.spacing_wavelengths, 1.0 / arr.num_elements, budgets, val, lev)  # fmt: skip
        pb, ob = codebook_cosines(sc)
        u = 2 * np.pi * arr.spacing_wavelengths
        g = mono[0] * (fejer(phi - pb, arr.nx, u) * fejer(om - ob, arr.ny, u) / arr.num_elements) ** 2
        for t, p in enumerate(budgets):
            assert val[0, t] == pytest.approx(_reference_water_fill(g, p), rel=1e-7, abs=1e-9)


def test_comm_dual_value_matches_brute_force():
    """phi = max over the box of log2(1 + sum eta x) - mu . eta, against a dense grid (M = 2)."""
    rng = np.random.default_rng(3)
    grid = np.linspace(0.0, 1.0, 401)
    e1, e2 = np.meshgrid(grid, grid, indexing="ij")
    for _ in range(25):
        p = float(rng.uniform(1, 20))
        x = 10.0 ** rng.uniform(-2, 4, 2)
        mu = np.where(rng.random(2) < 0.2, 0.0, 10.0 ** rng.uniform(-3, 1, 2))
        phi, eta = comm_dual_value(x, mu, p)
        brute = np.log2(1 + p * (e1 * x[0] + e2 * x[1])) - p * (mu[0] * e1 + mu[1] * e2)
        assert float(phi) >= brute.max() - 1e-9
        assert float(phi) <= brute.max() + 0.01 * (1 + abs(brute.max()))  # grid resolution
        assert np.all(eta >= 0) and np.all(eta <= p * (1 + 1e-12))
        at_eta = math.log2(1 + float(eta @ x)) - float(mu @ eta)
        assert at_eta == pytest.approx(float(phi), rel=1e-9, abs=1e-9)
    # mu = 0: every BS at full power
    phi, _ = comm_dual_value(np.array([3.0, 5.0]), np.zeros(2), 2.0)
    assert float(phi) == pytest.approx(math.log2(1 + 2.0 * 8.0), rel=1e-12)


def _dp_reference(reward, nx, ny, rows, start, end):
    """The DP's value by plain loops over every cell and every move of the stencil."""
    n_slots = reward.shape[0]
    val = np.where(start, reward[0], -np.inf)
    for n in range(1, n_slots):
        new = np.full(nx * ny, -np.inf)
        for i in range(nx):
            for j in range(ny):
                best = -np.inf
                for dj, w in rows:
                    for di in range(-w, w + 1):
                        ii, jj = i + di, j + dj
                        if 0 <= ii < nx and 0 <= jj < ny:
                            best = max(best, val[ii * ny + jj])
                new[i * ny + j] = best + reward[n, i * ny + j]
        val = new
    return float(np.where(end, val, -np.inf).max())


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_dp_matches_plain_loops_and_its_path_is_a_feasible_optimum(seed):
    rng = np.random.default_rng(seed)
    nx, ny, n_slots = 9, 7, 6
    rows = _stencil(10.0, 14.0 + 6.0 * seed)
    reward = rng.normal(size=(n_slots, nx * ny))
    reward[rng.random(reward.shape) < 0.3] = -np.inf  # cells off reach
    start = rng.random(nx * ny) < 0.3
    end = rng.random(nx * ny) < 0.3
    start[0] = end[-1] = True
    ref = _dp_reference(reward, nx, ny, rows, start, end)
    assert np.isfinite(ref)
    value, path = _dp(reward, _Grid(0.0, 0.0, nx, ny, 10.0), rows, start, end)
    assert value == ref  # the same additions and maxima: exactly equal
    assert start[path[0]] and end[path[-1]]
    assert float(reward[np.arange(n_slots), path].sum()) == pytest.approx(value, rel=1e-12)
    moves = {(di, dj) for dj, w in rows for di in range(-w, w + 1)}
    for a, b in zip(path[:-1], path[1:], strict=True):
        assert (b // ny - a // ny, b % ny - a % ny) in moves
    with pytest.raises(InputError, match="no path"):  # no end cell reachable
        _dp(reward, _Grid(0.0, 0.0, nx, ny, 10.0), rows, start, np.zeros(nx * ny, dtype=bool))


def test_certified_gap_and_bad_input():
    assert certified_gap(90.0, 100.0) == pytest.approx(0.1)
    with pytest.raises(InputError, match="bound"):
        certified_gap(1.0, 0.0)
    with pytest.raises(InputError, match="plan_sum_rate"):
        certified_gap(float("nan"), 10.0)
    sc = get_scenario("paper-1")
    with pytest.raises(InputError, match="unknown bound option"):
        upper_bound(sc, cell=3)
    with pytest.raises(InputError, match="cell_m"):
        upper_bound(sc, cell_m=-1.0)
    # another channel model (a future scenario field): the bound's gains would not hold
    other = sc.with_overrides(mi_min_bits=1.0)
    object.__setattr__(other, "channel", {"model": "rician", "k_factor_db": 5.0})
    with pytest.raises(InputError, match="channel.model"):
        upper_bound(other)


# --- (a) closed form -----------------------------------------------------------------------


def _hover_scenario(mi_min: float) -> Scenario:
    """One BS, one UAV that starts and ends over it (the best plan hovers there)."""
    return get_scenario(
        "paper-1",
        num_slots=4,
        duration_s=4.0,
        bs_positions_m=[[100.0, 50.0]],
        start_m=[[100.0, 50.0]],
        end_m=[[100.0, 50.0]],
        altitude_m=[80.0],
        mi_min_bits=mi_min,
        codebook={"q": 2, "l": 4, "zenith_deg": [0, 90], "azimuth_deg": [-180, 180]},
    )


def test_closed_form_one_bs_one_uav_hovering():
    """With R_min -> 0 the bound is N log2(1 + P beta0 Np / (sigma^2 H^2)): the hover plan's rate."""
    sc = _hover_scenario(1e-6)
    closed = sc.num_slots * math.log2(
        1 + sc.p_comm_max_w * sc.beta0 * sc.array.num_elements / (sc.noise_uav_w * 80.0**2)
    )
    b = upper_bound(sc, mu_iters=5)
    assert b.rate_part == pytest.approx(closed, rel=1e-5)
    # the hover plan: full comm power, sensing at full energy, the smallest delta meeting R_min
    n = sc.num_slots
    traj = np.broadcast_to(sc.start_xy, (n, 1, 2)).copy()
    comm = np.full((n, 1, 1), sc.p_comm_max_w)
    sense = np.full((n, 1, sc.num_beams), sc.p_sense_max_w)
    mi_full = evaluate(sc, traj, np.ones(n), comm, sense, check=False).radar_mi
    delta = np.full(n, sc.mi_min_bits / mi_full * (1 + 1e-9))
    ev = evaluate(sc, traj, delta, comm, sense)
    assert ev.feasible
    assert ev.sum_rate <= b.value <= closed * (1 + 1e-5)
    assert b.value == pytest.approx(closed, rel=1e-5)
    assert certified_gap(ev.sum_rate, b) < 1e-5


def test_larger_mi_budget_costs_rate_and_the_hover_plan_stays_below():
    sc = _hover_scenario(0.0)
    n = sc.num_slots
    traj = np.broadcast_to(sc.start_xy, (n, 1, 2)).copy()
    coef = sensing_coefficients(traj, sc)
    _, full = optimize_sensing_power(coef, np.ones(n), sc)
    sc = sc.with_overrides(mi_min_bits=0.6 * float(full.sum()) / sc.num_beams)  # needs delta ~ 0.6
    b = upper_bound(sc, mu_iters=5)
    assert b.sensing_part > 0 and b.lam > 0
    comm = np.full((n, 1, 1), sc.p_comm_max_w)
    checked = 0
    for d in np.linspace(0.05, 1.0, 20):
        sense, _ = optimize_sensing_power(coef, np.full(n, d), sc)
        ev = evaluate(sc, traj, np.full(n, d), comm, sense)
        if ev.feasible:
            assert ev.sum_rate <= b.value
            checked += 1
    assert checked >= 5


def test_bound_against_brute_force_on_a_three_slot_instance():
    """K = M = 1, N = 3: only q[1] is free. The optimum over a 0.5 m grid of q[1] and a grid of
    (delta_0, delta_1, delta_2) (full comm power, exact single-BS water-filling sensing powers)
    is below the bound, and the bound is close to it (no interference and no split here)."""
    sc = get_scenario(
        "paper-1", num_slots=3, duration_s=3.0, bs_positions_m=[[30.0, 10.0]], start_m=[[0.0, 0.0]],
        end_m=[[40.0, 0.0]], altitude_m=[60.0], mi_min_bits=0.0,
        codebook={"q": 3, "l": 4, "zenith_deg": [0, 90], "azimuth_deg": [-180, 180]},
    )  # fmt: skip
    x, y = np.meshgrid(np.linspace(-5, 45, 101), np.linspace(-30, 30, 121), indexing="ij")
    q1 = np.column_stack([x.ravel(), y.ravel()])
    step = sc.max_step_m
    q1 = q1[(np.linalg.norm(q1 - sc.start_xy[0], axis=1) <= step) & (np.linalg.norm(q1 - sc.end_xy[0], axis=1) <= step)]
    traj = np.empty((len(q1), 3, 1, 2))
    traj[:, 0, 0], traj[:, 1, 0], traj[:, 2, 0] = sc.start_xy[0], q1, sc.end_xy[0]
    rate = np.log2(1 + sc.p_comm_max_w * channel_gains(traj, sc)[..., 0, 0, 0] / sc.noise_uav_w)  # (P, 3)
    coef = sensing_coefficients(traj, sc)
    deltas = np.linspace(0.0, 1.0, 51)
    mi = np.stack(
        [d * optimize_sensing_power(coef, np.full((len(q1), 3), max(d, 1e-9)), sc)[1] / sc.num_beams for d in deltas],
        axis=-1,
    )  # (P, 3, D): slot MI at each delta
    rows = np.arange(len(q1))
    full = float(mi[..., -1].sum(axis=1).max())
    for frac, slack in ((0.0, 1.005), (0.3, 1.06), (0.7, 1.25)):
        target = frac * full
        best = 0.0
        for a in range(len(deltas)):
            for b in range(len(deltas)):
                need = (target - mi[:, 0, a] - mi[:, 1, b]) * (1 + 1e-9)
                c = np.argmax(mi[:, 2, :] >= need[:, None], axis=1)
                ok = mi[rows, 2, c] >= need
                if ok.any():
                    v = (1 - deltas[a]) * rate[:, 0] + (1 - deltas[b]) * rate[:, 1] + (1 - deltas[c]) * rate[:, 2]
                    best = max(best, float(v[ok].max()))
        bound = upper_bound(sc.with_overrides(mi_min_bits=target), cell_m=2.0, mu_iters=5).value
        assert best <= bound <= slack * best, (frac, best, bound)


# --- (b) the bound against feasible plans --------------------------------------------------


def _smallest_delta(sc: Scenario, traj: np.ndarray, weights: np.ndarray):
    """delta = c * weights (capped at 1) with the smallest c meeting R_min at allocator powers."""
    coef = sensing_coefficients(traj, sc)

    def mi(c: float):
        delta = np.minimum(c * weights, 1.0)
        sense, val = optimize_sensing_power(coef, delta, sc)
        return float((delta * val).sum() / sc.num_beams), delta, sense

    top, delta, sense = mi(1.0 / weights.min())
    if top < sc.mi_min_bits * (1 + 1e-6):
        return None
    lo, hi = 0.0, 1.0 / weights.min()
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if mi(mid)[0] >= sc.mi_min_bits * (1 + 1e-6):
            hi = mid
        else:
            lo = mid
    return mi(hi)[1:]


def _random_trajectory(rng: np.random.Generator, sc: Scenario) -> np.ndarray:
    """Straight lines plus a smooth random detour (zero at the ends), scaled to the speed limit."""
    base = straight_line_trajectory(sc)
    n = sc.num_slots
    off = rng.normal(0.0, 1.0, base.shape).cumsum(axis=0)
    off -= off[0]
    off -= np.linspace(0.0, 1.0, n)[:, None, None] * off[-1]
    step = sc.max_step_m * (1 - 1e-9)
    lo, hi = 0.0, 1e4
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        if np.linalg.norm(np.diff(base + mid * off, axis=0), axis=-1).max() <= step:
            lo = mid
        else:
            hi = mid
    return base + lo * rng.uniform(0.2, 1.0) * off


def _feasible_plans(rng: np.random.Generator, sc: Scenario):
    """(name, traj, delta, comm, sense) plans meeting every constraint but possibly separation."""
    n = sc.num_slots
    trajs = {
        "straight": straight_line_trajectory(sc),
        "greedy": greedy_trajectory(sc),
        "random": _random_trajectory(rng, sc),
    }
    for name, traj in trajs.items():
        gains = channel_gains(traj, sc)
        for cname, comm in (
            ("allocator", optimize_comm_power(gains, sc.p_comm_max_w, sc.noise_uav_w)[0]),
            ("uniform", np.full((n, sc.num_bs, sc.num_uavs), sc.p_comm_max_w / sc.num_uavs)),
        ):
            for weights in (np.ones(n), rng.uniform(0.1, 1.0, n)):
                found = _smallest_delta(sc, traj, weights)
                if found is not None:
                    delta, sense = found
                    yield f"{name}/{cname}", traj, delta, comm, sense


@SETTINGS
@given(
    seed=st.integers(0, 2**32 - 1),
    k=st.integers(1, 2),
    m=st.integers(1, 2),
    n=st.integers(3, 6),
    frac=st.floats(0.0, 0.9),
)
def test_bound_is_above_every_feasible_plan(seed, k, m, n, frac):
    rng = np.random.default_rng(seed)
    sc = make_random_scenario(rng, num_uavs=k, num_bs=m, num_slots=n)
    sc = sc.with_overrides(codebook={"q": 2, "l": 3, "zenith_deg": [0, 90], "azimuth_deg": [-180, 180]})
    # an MI budget that the straight trajectory meets at delta = 1 (so that feasible plans exist)
    straight = straight_line_trajectory(sc)
    _, full = optimize_sensing_power(sensing_coefficients(straight, sc), np.ones(n), sc)
    sc = sc.with_overrides(mi_min_bits=frac * float(full.sum()) / sc.num_beams)
    cell = float(rng.choice([2.0, 5.0, 12.0]))
    b = upper_bound(sc, cell_m=cell, mu_iters=8)
    assert b.value <= b.rate_part * (1 + 1e-12)
    checked = 0
    for name, traj, delta, comm, sense in _feasible_plans(rng, sc):
        ev = evaluate(sc, traj, delta, comm, sense)
        assert {v.constraint for v in ev.violations} <= {"separation"}, name
        assert ev.sum_rate <= b.value, (name, ev.sum_rate, b.value)
        checked += 1
    assert checked >= 2  # the straight trajectory with both power choices, at least


@pytest.mark.parametrize("seed", range(4))
def test_bound_is_above_the_optimizer_plans(seed):
    """The AO-SCA oracle's plans (proposed and best-server schemes) on small random scenarios."""
    rng = np.random.default_rng(100 + seed)
    sc = make_random_scenario(rng, num_uavs=1 + seed % 2, num_bs=1 + (seed // 2) % 2, num_slots=3 + seed % 3)
    sc = sc.with_overrides(codebook={"q": 2, "l": 3, "zenith_deg": [0, 90], "azimuth_deg": [-180, 180]})
    b = upper_bound(sc, mu_iters=10)
    for scheme in ("proposed", "best-server"):
        res = solve(sc, scheme, max_iter=2)
        assert res.plan is not None and res.plan.metrics["feasible"]
        assert res.plan.metrics["sum_rate"] <= b.value
        assert 0 <= certified_gap(res.plan.metrics["sum_rate"], b) < 1


# --- (c) paper size ------------------------------------------------------------------------


@pytest.mark.slow
def test_paper1_bound_is_above_the_best_known_plan():
    sc = get_scenario("paper-1", mi_min_bits=60.0)
    b = upper_bound(sc)
    print(f"paper-1 R60 bound {b.value:.2f} (rate part {b.rate_part:.2f}, {b.time_s:.1f} s)")
    assert b.value >= 1466.15
    assert b.value < 1951.0  # tighter than the reference bound


def test_cli_prints_the_bound_and_writes_json(tmp_path, capsys):
    out = tmp_path / "bound.json"
    small = ["--scenario", "paper-1", "--set", "num_slots=4", "--set", "codebook.q=2", "--set", "codebook.l=2"]
    assert main(["bound", *small, "--mi-min", "5", "--cell-m", "25", "--mu-iters", "2", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "upper bound" in text and "sensing part" in text
    data = json.loads(out.read_text())
    assert data["value"] <= data["rate_part"] and data["mi_min_bits"] == 5.0
    assert main(["bound", *small, "--cell-m", "0"]) == 2
    assert "--cell-m" in capsys.readouterr().err


def test_large_missions_get_larger_cells_and_stay_valid():
    sc = _hover_scenario(0.1)
    fine = upper_bound(sc, mu_iters=2)
    coarse = upper_bound(sc, mu_iters=2, max_cells=60)
    assert coarse.cell_m > fine.cell_m == 5.0
    assert fine.grid_cells > 60 >= coarse.grid_cells
    n = sc.num_slots
    traj = np.broadcast_to(sc.start_xy, (n, 1, 2)).copy()
    comm = np.full((n, 1, 1), sc.p_comm_max_w)
    sense = np.full((n, 1, sc.num_beams), sc.p_sense_max_w)
    ev = evaluate(sc, traj, np.full(n, 0.5), comm, sense)
    assert ev.feasible and ev.sum_rate <= min(fine.value, coarse.value)
