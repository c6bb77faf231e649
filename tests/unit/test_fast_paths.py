"""The hot-path physics and allocator against their reference forms.

The phase-based Fejer kernel against :func:`fejer` (lobes, nulls, tiny offsets), the gains with
precomputed geometry/codebook against the plain calls, and the sensing coefficients against the
radar-gain einsum of MODEL.md.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from coisac_env.physics import (
    array_gain,
    beam_gains,
    channel_gains,
    codebook_cosines,
    direction_cosines,
    fejer,
    radar_gains,
    sensing_coefficients,
)
from coisac_env.physics.geometry import (
    axis_phases,
    codebook_directions,
    direction_phases,
    fejer_from_phases,
    slot_geometry,
)
from coisac_env.scenario import ArrayConfig, get_scenario


def _pairs(n: int, u: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """(x1, x2) with x1 - x2 at and around the main and grating lobes and the nulls."""
    x2 = rng.uniform(-1, 1, size=40)
    lobes = [2 * math.pi * k / u for k in range(-3, 4)]
    nulls = [2 * math.pi * k / (n * u) for k in range(1, 2 * n) if k % n]
    offsets = [0.0, 1e-13, -1e-10, 3e-8, -1e-7, 9e-7, 1.1e-6, -2e-6, 5e-6, 9e-5, 1.1e-4, 1e-3, 3e-2]
    diffs = np.array([c + o for c in lobes + nulls for o in offsets] + list(rng.uniform(-2.5, 2.5, 100)))
    return (x2[:, None] + diffs).ravel(), np.repeat(x2, len(diffs))


@pytest.mark.parametrize("n", [1, 2, 3, 5, 8, 16])
@pytest.mark.parametrize("d_over_lambda", [0.25, 0.5, 0.9, 1.5])
def test_phase_fejer_matches_fejer_at_lobes_nulls_and_tiny_offsets(n, d_over_lambda):
    u = 2 * math.pi * d_over_lambda
    x1, x2 = _pairs(n, u, np.random.default_rng(n))
    got = fejer_from_phases(axis_phases(x1, n, u), axis_phases(x2, n, u), n)
    ref = fejer(x1 - x2, n, u)
    np.testing.assert_allclose(got, ref, rtol=1e-10, atol=1e-10 * n * n)
    assert np.all(got >= -1e-12) and np.all(got <= n * n * (1 + 1e-12))
    same = fejer_from_phases(axis_phases(x2, n, u), axis_phases(x2, n, u), n)
    np.testing.assert_array_equal(same, n * n)  # F(0) = n^2 exactly


def test_beam_and_channel_gains_match_the_closed_form_array_gain(random_scenario, random_plan):
    rng = np.random.default_rng(5)
    for _ in range(10):
        sc = random_scenario(rng)
        traj = random_plan(rng, sc)[0]
        phi, omega, dist = direction_cosines(traj, sc.bs_xy, sc.altitudes)
        pb, ob = codebook_cosines(sc)
        ref = array_gain(phi[..., None], omega[..., None], pb, ob, sc.array) / sc.array.num_elements
        np.testing.assert_allclose(beam_gains(phi, omega, sc), ref, rtol=1e-10, atol=1e-11 * sc.array.num_elements)
        align = array_gain(phi[..., :, None], omega[..., :, None], phi[..., None, :], omega[..., None, :], sc.array)
        ref_c = (sc.beta0 / dist**2)[..., None] * align / sc.array.num_elements
        got_c = channel_gains(traj, sc)
        scale = np.max(ref_c, axis=-1, keepdims=True)
        np.testing.assert_allclose(got_c, ref_c, rtol=1e-10, atol=0)
        assert np.all(np.abs(got_c - ref_c) <= 1e-10 * scale)


def test_beam_gain_fallback_next_to_a_beam_direction():
    """UAV directions within 1e-9..1e-3 of a beam (both axes) take the per-axis fallback."""
    arr = ArrayConfig(nx=8, ny=8)
    sc = get_scenario("paper-1")
    cb = codebook_directions(sc)
    offsets = np.array([0.0, 1e-12, 1e-9, 1e-7, 3e-5, 1e-4, 1e-3])
    phi = cb.phi[17] + offsets
    omega = cb.omega[17] - offsets
    got = beam_gains(phi, omega, sc, cb)
    ref = array_gain(phi[:, None], omega[:, None], cb.phi, cb.omega, arr) / 64
    np.testing.assert_allclose(got, ref, rtol=1e-10, atol=1e-11 * 64)
    assert got[0, 17] == 64.0


def test_precomputed_geometry_and_codebook_give_identical_results(random_scenario, random_plan):
    rng = np.random.default_rng(2)
    for _ in range(5):
        sc = random_scenario(rng)
        traj = random_plan(rng, sc)[0]
        geo = slot_geometry(traj, sc)
        cb = codebook_directions(sc)
        np.testing.assert_array_equal(channel_gains(traj, sc, geo), channel_gains(traj, sc))
        plain = sensing_coefficients(traj, sc)
        for coef in (sensing_coefficients(traj, sc, cb, geo), sensing_coefficients(traj, sc, codebook_cosines(sc))):
            np.testing.assert_array_equal(coef.signal, plain.signal)
            np.testing.assert_array_equal(coef.cross, plain.cross)
        np.testing.assert_array_equal(geo.phases, direction_phases(geo.phi, geo.omega, sc.array))


def test_sensing_coefficients_match_the_radar_gain_einsum(random_scenario, random_plan):
    rng = np.random.default_rng(9)
    for _ in range(8):
        sc = random_scenario(rng)
        traj = random_plan(rng, sc)[0]
        phi, omega, dist = direction_cosines(traj, sc.bs_xy, sc.altitudes)
        s = beam_gains(phi, omega, sc)
        bs = radar_gains(dist, sc.radar_ref_gain)
        ref = np.einsum("...jmk,...mkb,...jkb->...mjb", bs, s, s)
        coef = sensing_coefficients(traj, sc)
        diag = np.arange(sc.num_bs)
        np.testing.assert_allclose(coef.signal, ref[..., diag, diag, :], rtol=1e-12, atol=1e-300)
        ref[..., diag, diag, :] = 0.0
        np.testing.assert_allclose(coef.cross, ref, rtol=1e-12, atol=1e-300)


# --- allocator ------------------------------------------------------------------------------
def _reference_ascent(gains, p_max, noise_w, init, iterations):
    """The allocator's ascent written plainly (per-BS einsums, one proposal at a time)."""
    k = gains.shape[-1]
    diag = np.diagonal(gains, axis1=-2, axis2=-1)
    off = gains * (1.0 - np.eye(k))

    def terms(eta):
        sig = np.einsum("...mk,...mk->...k", diag, eta)
        return sig + np.einsum("...mki,...mi->...k", off, eta) + noise_w, np.einsum(
            "...mki,...mi->...k", off, eta
        ) + noise_w

    def project(x):
        y = np.maximum(x, 0.0)
        if y.sum() <= p_max:
            return y
        u = -np.sort(-x)
        css = np.cumsum(u) - p_max
        rho = np.flatnonzero(u - css / np.arange(1, len(x) + 1) > 0)[-1]
        return np.maximum(x - css[rho] / (rho + 1.0), 0.0)

    eta = np.array(init, dtype=float)
    tot, inn = terms(eta)
    val = np.log2(tot / inn).sum()
    newton, plain = 1.0, None
    for _ in range(iterations):
        grad = np.einsum("mki,k->mi", off, 1 / tot - 1 / inn) + diag / tot
        hess = np.einsum("mki,k->mi", off**2, 1 / inn**2 - 1 / tot**2) - diag**2 / tot**2
        curv = np.maximum(-hess, np.abs(grad) / (0.25 * p_max))
        if plain is None:
            plain = 0.25 * p_max / max(np.sqrt((grad**2).sum()), 1e-300)
        cands = [np.array([project(r) for r in eta + s * d]) for s, d in ((newton, grad / curv), (plain, grad))]
        vals = [np.log2(np.divide(*terms(c))).sum() for c in cands]
        ok = [v > val for v in vals]
        best = int(vals[1] > vals[0])
        if vals[best] > val:
            eta, val = cands[best], vals[best]
            tot, inn = terms(eta)
        newton = min(2 * newton, 1.0) if ok[0] else newton * 0.25
        plain = plain * 2 if ok[1] else plain * 0.25
    return eta, val


def test_vectorized_ascent_matches_the_plain_ascent():
    from coisac_env.allocation import ascend_comm_power, uniform_comm_power

    sc = get_scenario("paper-1")
    rng = np.random.default_rng(3)
    pos = rng.uniform([-50, -250], [550, 300], size=(40, sc.num_uavs, 2))
    gains = channel_gains(pos, sc)
    init = uniform_comm_power(gains, sc.p_comm_max_w)
    eta, val = ascend_comm_power(gains, sc.p_comm_max_w, sc.noise_uav_w, init, iterations=8)
    for s in range(len(pos)):
        ref_eta, ref_val = _reference_ascent(gains[s], sc.p_comm_max_w, sc.noise_uav_w, init[s], 8)
        assert val[s] == pytest.approx(ref_val, rel=1e-12)
        np.testing.assert_allclose(eta[s], ref_eta, rtol=1e-9, atol=1e-9 * sc.p_comm_max_w)


def _kernel_ranking(gains, noise, p_max, count, use_log):
    from coisac_env import _allocation_kernels as kernels
    from coisac_env.allocation import support_subsets

    m, k = gains.shape[0], gains.shape[1]
    p = np.empty((m * k, 2 * k))
    kernels._fill_terms(gains, p)
    top = np.empty(count, dtype=np.int64)
    ok = kernels._rank_patterns(p, noise, support_subsets(m, k, p_max), m, count, use_log, top)
    return ok, top


def test_pattern_ranking_matches_the_log_sum_ranking():
    """The compiled ranking (products of ratios, or logs) picks the patterns a stable argsort of
    the exact objective over every pattern picks, in the same order."""
    from coisac_env.allocation import comm_objective, support_patterns

    sc = get_scenario("paper-1")
    rng = np.random.default_rng(4)
    pos = rng.uniform([-50, -250], [550, 300], size=(64, sc.num_uavs, 2))
    gains = channel_gains(pos, sc)  # (64, M, K, K)
    patterns = support_patterns(sc.num_bs, sc.num_uavs, sc.p_comm_max_w)
    for g in gains:
        ref = np.argsort(-comm_objective(g, patterns, sc.noise_uav_w), kind="stable")[:4]
        for use_log in (False, True):
            ok, top = _kernel_ranking(g, sc.noise_uav_w, sc.p_comm_max_w, 4, use_log)
            assert ok
            np.testing.assert_array_equal(top, ref)


def test_pattern_ranking_reports_overflowing_products():
    """Ratios near 1e200 overflow the product: the kernel says so and the log ranking is used."""
    from coisac_env.allocation import comm_objective, optimize_comm_power, support_patterns

    k = 3
    gains = np.full((1, k, k), 1e-3) + np.diag([1e200, 2e200, 3e200])[None]
    patterns = support_patterns(1, k, 1.0)
    ok, _ = _kernel_ranking(gains, 1.0, 1.0, 2, False)
    assert not ok
    ok, top = _kernel_ranking(gains, 1.0, 1.0, 2, True)
    ref = np.argsort(-comm_objective(gains, patterns, 1.0), kind="stable")[:2]
    assert ok and list(top) == list(ref)
    eta, val = optimize_comm_power(gains, 1.0, 1.0, num_starts=2)
    assert np.isfinite(val) and val >= comm_objective(gains, patterns[ref[0]], 1.0) - 1e-9


@pytest.mark.parametrize(("m", "k"), [(1, 1), (1, 3), (2, 2), (3, 1), (2, 4), (3, 5)])
def test_pattern_ranking_enumerates_every_support_pattern(m, k):
    """Every (M, K), the vertex-only regime (3, 5) included: the odometer visits the patterns of
    support_patterns in order, and picks the best by the exact objective."""
    from coisac_env.allocation import comm_objective, support_patterns

    rng = np.random.default_rng(10 * m + k)
    patterns = support_patterns(m, k, 2.0)
    for _ in range(5):
        gains = rng.lognormal(0, 2, size=(m, k, k))
        count = min(3, len(patterns))
        ref = np.argsort(-comm_objective(gains, patterns, 0.1), kind="stable")[:count]
        ok, top = _kernel_ranking(gains, 0.1, 2.0, count, False)
        assert ok
        np.testing.assert_array_equal(top, ref)
