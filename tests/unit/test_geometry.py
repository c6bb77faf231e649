"""Geometry against loops and closed forms: distances, direction cosines, steering vectors,
the Fejer kernel, array gains and the codebook."""

from __future__ import annotations

import math

import numpy as np
import pytest
from reference_model import codebook_angles_deg, cosines, fejer_sum, steering

from coisac_env.physics import (
    array_gain,
    beam_gains,
    channel_gains,
    codebook_angles,
    codebook_cosines,
    comm_sinr,
    direction_cosines,
    fejer,
    slant_distance,
    steering_vector,
)
from coisac_env.scenario import ArrayConfig, get_scenario


def test_distances_and_cosines_match_loops_with_unequal_altitudes(rng, random_scenario, random_plan):
    for _ in range(10):
        sc = random_scenario(rng, alt_spread_m=120.0)
        traj = random_plan(rng, sc)[0]
        phi, omega, dist = direction_cosines(traj, sc.bs_xy, sc.altitudes)
        np.testing.assert_array_equal(slant_distance(traj, sc.bs_xy, sc.altitudes), dist)
        assert phi.shape == (sc.num_slots, sc.num_bs, sc.num_uavs)
        for n in range(sc.num_slots):
            for m in range(sc.num_bs):
                for k in range(sc.num_uavs):
                    ref = cosines(sc, traj[n, k], k, m)
                    np.testing.assert_allclose((phi[n, m, k], omega[n, m, k], dist[n, m, k]), ref, rtol=1e-13)
        # A unit direction: Phi^2 + Omega^2 + (H/D)^2 = 1.
        np.testing.assert_allclose(phi**2 + omega**2 + (sc.altitudes / dist) ** 2, 1.0, rtol=1e-12)


@pytest.mark.parametrize("nx, ny, d_over_lambda", [(1, 1, 0.5), (3, 2, 0.5), (4, 5, 0.8), (2, 3, 1.7), (8, 8, 0.5)])
def test_steering_vector_is_the_kron_of_the_axis_vectors(rng, nx, ny, d_over_lambda):
    arr = ArrayConfig(nx=nx, ny=ny, wavelength_m=0.07, spacing_m=0.07 * d_over_lambda)
    phi = rng.uniform(-1, 1, size=6)
    omega = rng.uniform(-1, 1, size=6) * np.sqrt(1 - phi**2)
    a = steering_vector(phi, omega, arr)
    assert a.shape == (6, nx * ny)
    for t in range(6):
        ref = steering(phi[t], omega[t], arr)
        np.testing.assert_allclose(a[t], ref, rtol=0, atol=1e-12)
        # Element index i_x * Ny + i_y, a_x[i] = exp(-j 2 pi i d Phi / lambda).
        ix, iy = nx - 1, ny - 1
        expected = np.exp(-2j * np.pi * d_over_lambda * (ix * phi[t] + iy * omega[t]))
        assert a[t, ix * ny + iy] == pytest.approx(expected, abs=1e-12)
    np.testing.assert_allclose(np.sum(np.abs(a) ** 2, axis=-1), nx * ny, rtol=1e-13)  # ||a||^2 = Np


def test_steering_vector_batched_shape_matches_elementwise():
    arr = ArrayConfig(nx=3, ny=4)
    phi = np.linspace(-0.9, 0.9, 10).reshape(2, 5)
    omega = np.linspace(0.3, -0.3, 10).reshape(2, 5)
    a = steering_vector(phi, omega, arr)
    assert a.shape == (2, 5, 12)
    for i in range(2):
        for j in range(5):
            np.testing.assert_allclose(a[i, j], steering(phi[i, j], omega[i, j], arr), atol=1e-13)


def _fejer_points(n: int, u: float) -> np.ndarray:
    lobes = [2 * math.pi * k / u for k in range(-2, 3)]  # main (k = 0) and grating lobes
    nulls = [2 * math.pi * k / (n * u) for k in range(1, 2 * n) if k % n]  # zeros of F_n
    offsets = [0.0, 1e-13, -1e-10, 3e-8, -1e-7, 9e-7, 1.1e-6, -2e-6, 5e-6, 1e-4, 3e-3]
    pts = [c + o for c in lobes + nulls for o in offsets]
    return np.array(pts + list(np.linspace(-2.5, 2.5, 101)))


@pytest.mark.parametrize("n", [1, 2, 3, 5, 8])
@pytest.mark.parametrize("d_over_lambda", [0.5, 0.9, 1.5])
def test_fejer_equals_the_explicit_sum_including_lobes_and_nulls(n, d_over_lambda):
    u = 2 * math.pi * d_over_lambda
    x = _fejer_points(n, u)
    got = fejer(x, n, u)
    ref = np.array([fejer_sum(v, n, u) for v in x])
    # Relative agreement where F is not tiny; near the nulls an absolute floor (F ~ n^2 eps).
    np.testing.assert_allclose(got, ref, rtol=1e-8, atol=1e-10 * n * n)
    assert np.all(got >= -1e-12) and np.all(got <= n * n * (1 + 1e-12))
    np.testing.assert_allclose(fejer(np.zeros(3), n, u), n * n, rtol=0)  # F(0) = n^2 exactly


def test_array_gain_equals_inner_products_of_steering_vectors(rng):
    for arr in (ArrayConfig(nx=4, ny=3), ArrayConfig(nx=2, ny=5, wavelength_m=0.1, spacing_m=0.13)):
        p1, o1, p2, o2 = rng.uniform(-0.7, 0.7, size=(4, 20))
        got = array_gain(p1, o1, p2, o2, arr)
        for t in range(20):
            ref = abs(np.vdot(steering(p1[t], o1[t], arr), steering(p2[t], o2[t], arr))) ** 2
            assert got[t] == pytest.approx(ref, rel=1e-9, abs=1e-9)
        np.testing.assert_allclose(array_gain(p1, o1, p1, o1, arr), arr.num_elements**2, rtol=1e-14)


def test_codebook_angles_are_the_bin_centres(random_scenario):
    rng = np.random.default_rng(7)
    for sc in [get_scenario("paper-1")] + [random_scenario(rng) for _ in range(5)]:
        theta, phi = codebook_angles(sc.codebook)
        ref = np.radians(np.array(codebook_angles_deg(sc)))
        np.testing.assert_allclose(theta, ref[:, 0], rtol=1e-14, atol=1e-15)
        np.testing.assert_allclose(phi, ref[:, 1], rtol=1e-14, atol=1e-15)
        pb, ob = codebook_cosines(sc)
        np.testing.assert_allclose(pb, np.sin(ref[:, 0]) * np.cos(ref[:, 1]), atol=1e-15)
        np.testing.assert_allclose(ob, np.sin(ref[:, 0]) * np.sin(ref[:, 1]), atol=1e-15)


def test_paper_codebook_values():
    theta, phi = codebook_angles(get_scenario("paper-1").codebook)
    assert theta.shape == phi.shape == (112,)
    # b = q * L + l: beam 0 is (q=0, l=0), beam 17 is (q=1, l=1), beam 111 is (q=6, l=15).
    assert math.degrees(theta[0]) == pytest.approx(90 / 14)
    assert math.degrees(phi[0]) == pytest.approx(-180 + 22.5 / 2)
    assert math.degrees(theta[17]) == pytest.approx(1.5 * 90 / 7)
    assert math.degrees(phi[17]) == pytest.approx(-180 + 1.5 * 22.5)
    assert math.degrees(theta[111]) == pytest.approx(6.5 * 90 / 7)
    assert math.degrees(phi[111]) == pytest.approx(180 - 22.5 / 2)


# --- closed forms -------------------------------------------------------------------------
def test_one_bs_one_uav_overhead_sinr_closed_form():
    h, eta = 73.0, 4.0
    sc = get_scenario(
        "paper-1",
        num_slots=2,
        altitude_m=[h],
        bs_positions_m=[[12.0, -7.0]],
        start_m=[[12.0, -7.0]],
        end_m=[[12.0, -7.0]],
        beta0=1.7,
        **{"array.nx": 5, "array.ny": 3},
    )
    traj = np.tile(sc.start_xy, (2, 1, 1))
    gains = channel_gains(traj, sc)
    sinr = comm_sinr(gains, np.full((2, 1, 1), eta), sc.noise_uav_w)
    expected = eta * 1.7 * 15 / (h**2 * sc.noise_uav_w)
    np.testing.assert_allclose(sinr, expected, rtol=1e-13)


def test_two_uavs_on_the_same_ray_get_cross_gain_beta_np():
    # From BS at (100, 50): UAV 0 at offset (30, 40) and H=60; UAV 1 at (60, 80), H=120: same ray.
    v = np.array([100.0, 50.0])
    sc = get_scenario(
        "paper-1",
        num_slots=2,
        altitude_m=[60.0, 120.0],
        bs_positions_m=[v.tolist(), [400.0, -300.0]],
        start_m=[(v + [30, 40]).tolist(), (v + [60, 80]).tolist()],
        end_m=[(v + [30, 40]).tolist(), (v + [60, 80]).tolist()],
        **{"array.nx": 4, "array.ny": 6, "array.spacing_m": 0.07},
    )
    traj = np.tile(sc.start_xy, (2, 1, 1))
    phi, omega, dist = direction_cosines(traj, sc.bs_xy, sc.altitudes)
    np.testing.assert_allclose(phi[:, 0, 0], phi[:, 0, 1], rtol=1e-15)
    np.testing.assert_allclose(omega[:, 0, 0], omega[:, 0, 1], rtol=1e-15)
    gains = channel_gains(traj, sc)
    beta = sc.beta0 / dist**2
    for k, i in ((0, 1), (1, 0), (0, 0), (1, 1)):
        np.testing.assert_allclose(gains[:, 0, k, i], beta[:, 0, k] * 24, rtol=1e-12)
    # From the other BS the two are not aligned: the cross gain is below beta * Np.
    assert np.all(gains[:, 1, 0, 1] < beta[:, 1, 0] * 24 * (1 - 1e-3))


def test_uav_on_a_codebook_direction_gets_full_beam_gain():
    sc = get_scenario("paper-1", **{"codebook.q": 3, "codebook.l": 5, "array.nx": 4, "array.ny": 3})
    theta, phi = codebook_angles(sc.codebook)
    bs = sc.bs_xy
    for b in (0, 4, 7, 14):
        for m in range(sc.num_bs):
            h = sc.altitudes[0]
            offset = h * math.tan(theta[b]) * np.array([math.cos(phi[b]), math.sin(phi[b])])
            traj = np.broadcast_to(bs[m] + offset, (1, 1, 2))
            p, o, _ = direction_cosines(traj, bs, sc.altitudes[:1])
            s = beam_gains(p, o, sc)  # (1, M, 1, B)
            assert s[0, m, 0, b] == pytest.approx(12.0, rel=1e-12)
            assert np.all(s <= 12.0 * (1 + 1e-12))
