"""The batched sensing-time block (one compiled call per multiplier) against the per-call reference.

The reference below is the block as it was before batching: MI_n(d) from the env's water-filling
(:func:`coisac_env.allocation.optimize_sensing_power`) and the physics' slot MI, one numpy call
per ternary step, and the same Lagrangian search around it. The batched block must give the
same MI values (to 1e-12 relative: the compiled loop scores the water-filling by running
products instead of a logarithm per beam) and the same deltas and powers.
"""

import numpy as np
import pytest

from coisac_env.allocation import optimize_sensing_power, sensing_time_argmax, sensing_time_mi, slot_mi_memo
from coisac_env.errors import InputError
from coisac_env.physics import sensing_coefficients
from coisac_env.physics.sensing import sensing_sinr, slot_mi
from coisac_env.plan import straight_line_trajectory
from coisac_env.scenario import get_scenario
from coisac_env.trajectories import greedy_trajectory
from optimizer.blocks.sensing_time import SlotMI, rate_coefficients, solve_sensing_time


def _ref_slot_mi(sc, coef, eta_unit, delta):
    """MI (P, N) and powers (P, N, M, B) of SlotMI, per call through numpy and the physics."""
    d = np.clip(np.asarray(delta, dtype=float), 0.0, 1.0)
    p = d.shape[0]
    bc = type(coef)(
        signal=np.broadcast_to(coef.signal, (p, *coef.signal.shape)),
        cross=np.broadcast_to(coef.cross, (p, *coef.cross.shape)),
        noise_w=coef.noise_w,
    )
    eta, _ = optimize_sensing_power(bc, d, sc)
    mi = slot_mi(sensing_sinr(bc, eta), d)
    if eta_unit is not None:
        with np.errstate(divide="ignore"):
            inv = np.where(d > 0, 1.0 / np.where(d > 0, d, 1.0), 0.0)
        eta_r = eta_unit * inv[..., None, None]
        mi_r = slot_mi(sensing_sinr(bc, eta_r), d)
        better = mi_r > mi
        eta = np.where(better[..., None, None], eta_r, eta)
        mi = np.where(better, mi_r, mi)
    return np.where(d > 0, mi, 0.0), eta


def _ref_per_slot(mi_of, r, lam, grid, mi_grid, refine):
    """The block's per-slot step as numpy calls: best grid point, ternary steps, midpoint."""
    val = -grid[:, None] * r[None, :] + lam * mi_grid
    g = np.argmax(val, axis=0)
    best_d, best_v = grid[g], val[g, np.arange(len(r))]
    if refine <= 0:
        return best_d
    lo = grid[np.maximum(g - 1, 0)]
    hi = grid[np.minimum(g + 1, len(grid) - 1)]
    for _ in range(refine):
        m1 = lo + (hi - lo) / 3.0
        m2 = hi - (hi - lo) / 3.0
        mi = mi_of(np.stack([m1, m2]))
        left = -m1 * r + lam * mi[0] >= -m2 * r + lam * mi[1]
        hi = np.where(left, m2, hi)
        lo = np.where(left, lo, m1)
    mid = 0.5 * (lo + hi)
    v = -mid * r + lam * mi_of(mid[None])[0]
    return np.where(v > best_v, mid, best_d)


def _ref_solve(sc, traj, eta_c, eta_s, target, grid_points=61, refine=16, bisect=30):
    """The Lagrangian search of solve_sensing_time with the per-call MI (non-uniform case)."""
    n = sc.num_slots
    r = rate_coefficients(sc, traj, eta_c)
    unit = SlotMI(sc, traj, eta_s).eta0
    coef = sensing_coefficients(traj, sc)

    def mi_of(d):
        return _ref_slot_mi(sc, coef, unit, d)[0]

    def total(d):
        return float(mi_of(d[None]).sum())

    grid = np.linspace(0.0, 1.0, grid_points)
    mi_grid = mi_of(np.broadcast_to(grid[:, None], (grid_points, n)))
    lam_hi = float(np.median(r) / max(float(mi_grid[-1].mean()), 1e-12))
    d_hi = _ref_per_slot(mi_of, r, lam_hi, grid, mi_grid, refine)
    while total(d_hi) < target:
        lam_hi *= 4.0
        d_hi = _ref_per_slot(mi_of, r, lam_hi, grid, mi_grid, refine)
    lam_lo = lam_hi / 4.0
    while True:
        d_lo = _ref_per_slot(mi_of, r, lam_lo, grid, mi_grid, refine)
        if total(d_lo) < target:
            break
        lam_hi, d_hi, lam_lo = lam_lo, d_lo, lam_lo / 4.0
    for _ in range(bisect):
        lam = float(np.sqrt(lam_lo * lam_hi))
        d = _ref_per_slot(mi_of, r, lam, grid, mi_grid, refine)
        if total(d) >= target:
            lam_hi, d_hi = lam, d
        else:
            lam_lo = lam
        if lam_hi / lam_lo - 1.0 < 1e-6:
            break
    return d_hi, _ref_slot_mi(sc, coef, unit, d_hi[None])[1][0]


def _case(kind: str, n_slots: int = 12):
    sc = get_scenario("paper-1", num_slots=n_slots, mi_min_bits=20.0)
    traj = straight_line_trajectory(sc) if kind == "straight" else greedy_trajectory(sc)
    n, m, k = sc.num_slots, sc.num_bs, sc.num_uavs
    eta_c = np.full((n, m, k), sc.p_comm_max_w / k)
    eta_s = optimize_sensing_power(sensing_coefficients(traj, sc), np.full(n, 0.4), sc)[0]
    eta_s[::3] *= 0.3  # current powers below the cap on some slots: the rescaled candidate matters there
    return sc, traj, eta_c, eta_s


@pytest.mark.parametrize("kind", ["straight", "greedy"])
@pytest.mark.parametrize("with_unit", [False, True])
def test_slot_mi_matches_the_per_call_physics(kind, with_unit):
    sc, traj, _, eta_s = _case(kind)
    f = SlotMI(sc, traj, eta_s if with_unit else None)
    rng = np.random.default_rng(3)
    d = rng.random((6, sc.num_slots))
    d[0, :2] = 0.0  # no sensing: MI 0, powers the water-filling at the floor budget
    d[1, :] = 1.0
    d[2, :] = rng.random(sc.num_slots) * 2e-3  # below the budget's delta floor
    mi, eta = f(d)
    ref_mi, ref_eta = _ref_slot_mi(sc, f.coef, f.eta0, d)
    np.testing.assert_allclose(mi, ref_mi, rtol=1e-12, atol=0.0)
    np.testing.assert_allclose(eta, ref_eta, rtol=1e-12, atol=1e-300)
    assert np.all(mi[0, :2] == 0.0)
    mi_only, none = f(d, powers=False)
    assert none is None and np.array_equal(mi_only, mi)


def test_argmax_matches_the_reference_step_and_the_memo_is_exact():
    sc, traj, eta_c, eta_s = _case("greedy")
    f = SlotMI(sc, traj, eta_s)
    r = rate_coefficients(sc, traj, eta_c)
    grid = np.linspace(0.0, 1.0, 21)
    mi_grid, _ = f(np.broadcast_to(grid[:, None], (len(grid), sc.num_slots)), powers=False)
    lam0 = float(np.median(r) / mi_grid[-1].mean())
    memo = slot_mi_memo()
    for lam in (lam0, 3.0 * lam0, lam0 * (1 + 1e-7), 0.2 * lam0):
        ref = _ref_per_slot(lambda x: _ref_slot_mi(sc, f.coef, f.eta0, x)[0], r, lam, grid, mi_grid, 8)
        d, mi = sensing_time_argmax(f.coef, r, lam, grid, mi_grid, sc, f.eta0, refine=8, memo=memo)
        np.testing.assert_allclose(d, ref, rtol=0.0, atol=1e-12)
        # the returned MI is MI_n(d) itself
        np.testing.assert_allclose(mi, sensing_time_mi(f.coef, d[None], sc, f.eta0, powers=False)[0][0], rtol=1e-14)
    # a repeated multiplier retraces its paths exactly: every evaluation is a memo hit
    size = len(memo)
    assert size > 0
    d1, mi1 = sensing_time_argmax(f.coef, r, 3.0 * lam0, grid, mi_grid, sc, f.eta0, refine=8, memo=memo)
    assert len(memo) == size
    d2, mi2 = sensing_time_argmax(f.coef, r, 3.0 * lam0, grid, mi_grid, sc, f.eta0, refine=8)
    assert np.array_equal(d1, d2) and np.array_equal(mi1, mi2)


@pytest.mark.parametrize("kind", ["straight", "greedy"])
@pytest.mark.parametrize("share", [0.3, 0.8])
def test_solve_equals_the_per_call_block(kind, share):
    sc, traj, eta_c, eta_s = _case(kind)
    full = float(SlotMI(sc, traj, eta_s)(np.ones((1, sc.num_slots)), powers=False)[0].sum())
    target = share * full
    d, eta, res = solve_sensing_time(sc, traj, eta_c, eta_s, target)
    d_ref, eta_ref = _ref_solve(sc, traj, eta_c, eta_s, target)
    assert res.ok and res.status == "lagrangian"
    np.testing.assert_allclose(d, d_ref, rtol=0.0, atol=1e-9)
    np.testing.assert_allclose(eta, eta_ref, rtol=1e-9, atol=1e-12)
    coef = sensing_coefficients(traj, sc)
    assert float(slot_mi(sensing_sinr(coef, eta), d).sum()) >= target * (1 - 1e-12)


def test_bad_shapes_are_refused():
    sc, traj, _, eta_s = _case("straight", 4)
    coef = sensing_coefficients(traj, sc)
    with pytest.raises(InputError, match="delta"):
        sensing_time_mi(coef, np.ones(4), sc)
    with pytest.raises(InputError, match="eta_unit"):
        sensing_time_mi(coef, np.ones((1, 4)), sc, eta_unit=eta_s[:, :1])
