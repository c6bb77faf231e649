"""Section III-C gradients against central finite differences (step 1e-4 m) and each other."""

from __future__ import annotations

import math

import numpy as np
import pytest
from reference_model import fejer_sum

from coisac_env.physics import (
    direction_cosine_jacobian,
    direction_cosines,
    directional_gain_and_grad,
    directional_gain_gradient,
    fejer,
    fejer_derivative,
    steering_vector,
    steering_vector_jacobian,
)

STEP_M = 1e-4


def central_difference(func, traj: np.ndarray, k: int, d: int, step: float = STEP_M) -> np.ndarray:
    """(f(traj + h e_kd) - f(traj - h e_kd)) / 2h, moving UAV k's coordinate d in every slot."""
    plus, minus = traj.copy(), traj.copy()
    plus[..., k, d] += step
    minus[..., k, d] -= step
    return (func(plus) - func(minus)) / (2 * step)


def _cases(rng, random_scenario, random_plan, count=6):
    for _ in range(count):
        sc = random_scenario(rng, alt_spread_m=100.0)
        traj = random_plan(rng, sc, jitter_m=30.0)[0]
        assert len(set(sc.altitude_m)) == sc.num_uavs  # unequal altitudes
        yield sc, traj


def test_direction_cosine_jacobian_matches_finite_differences(rng, random_scenario, random_plan):
    for sc, traj in _cases(rng, random_scenario, random_plan):
        jac = direction_cosine_jacobian(traj, sc.bs_xy, sc.altitudes)  # (N, M, K, 2, 2)
        assert jac.shape == (sc.num_slots, sc.num_bs, sc.num_uavs, 2, 2)
        for k in range(sc.num_uavs):
            for d in range(2):
                for c in range(2):  # c = 0: Phi, 1: Omega
                    fd = central_difference(
                        lambda t, c=c, sc=sc: direction_cosines(t, sc.bs_xy, sc.altitudes)[c], traj, k, d
                    )
                    np.testing.assert_allclose(jac[:, :, k, c, d], fd[:, :, k], rtol=1e-6, atol=1e-12)
                    others = [i for i in range(sc.num_uavs) if i != k]
                    assert np.all(fd[:, :, others] == 0)  # Phi_mi does not depend on q_k


def test_direction_cosine_jacobian_paper_formula_with_h_k():
    """The paper's expressions with H_k kept: dPhi/dx = ((y - v_y)^2 + H_k^2) / D^3, etc."""
    traj = np.array([[[30.0, -40.0], [5.0, 12.0]]])
    bs = np.array([[10.0, 20.0]])
    alt = np.array([50.0, 140.0])
    jac = direction_cosine_jacobian(traj, bs, alt)
    for k in range(2):
        dx, dy, h = traj[0, k, 0] - 10.0, traj[0, k, 1] - 20.0, alt[k]
        d3 = (dx * dx + dy * dy + h * h) ** 1.5
        expected = [[(dy * dy + h * h) / d3, -dx * dy / d3], [-dx * dy / d3, (dx * dx + h * h) / d3]]
        np.testing.assert_allclose(jac[0, 0, k], expected, rtol=1e-14)


def test_steering_vector_jacobian_matches_finite_differences(rng, random_scenario, random_plan):
    for sc, traj in _cases(rng, random_scenario, random_plan):
        a, da = steering_vector_jacobian(traj, sc)
        phi, omega, _ = direction_cosines(traj, sc.bs_xy, sc.altitudes)
        np.testing.assert_allclose(a, steering_vector(phi, omega, sc.array), atol=1e-13)

        def vec(t, sc=sc):
            p, o, _ = direction_cosines(t, sc.bs_xy, sc.altitudes)
            return steering_vector(p, o, sc.array)

        scale = 2 * math.pi * sc.array.spacing_wavelengths * max(sc.array.nx, sc.array.ny) / np.min(sc.altitudes)
        for k in range(sc.num_uavs):
            for d in range(2):
                fd = central_difference(vec, traj, k, d)
                np.testing.assert_allclose(da[:, :, k, :, d], fd[:, :, k], rtol=1e-6, atol=1e-8 * scale)


def test_directional_gain_gradient_matches_finite_differences(rng, random_scenario, random_plan):
    for sc, traj in _cases(rng, random_scenario, random_plan):
        ref = traj + rng.normal(0.0, 20.0, size=traj.shape)  # beamformers fixed at another trajectory
        g, grad = directional_gain_gradient(traj, ref, sc)
        n, m, k_count = sc.num_slots, sc.num_bs, sc.num_uavs
        assert g.shape == (n, m, k_count, k_count) and grad.shape == (n, m, k_count, k_count, 2)
        np_ = sc.array.num_elements
        assert np.all(g <= np_ * (1 + 1e-12)) and np.all(g >= 0)
        scale = np_ * 2 * math.pi * sc.array.spacing_wavelengths * max(sc.array.nx, sc.array.ny) / np.min(sc.altitudes)
        for k in range(k_count):
            for d in range(2):
                fd = central_difference(lambda t, ref=ref, sc=sc: directional_gain_gradient(t, ref, sc)[0], traj, k, d)
                np.testing.assert_allclose(grad[:, :, k, :, d], fd[:, :, k, :], rtol=1e-5, atol=1e-8 * scale)


def test_closed_form_gain_and_gradient_agree_with_literal_formula(rng, random_scenario, random_plan):
    for sc, traj in _cases(rng, random_scenario, random_plan, count=10):
        ref = traj + rng.normal(0.0, 20.0, size=traj.shape)
        ref[0] = traj[0]  # slot 0: beams exactly on the UAVs (the self terms sit on the main-lobe peak)
        g_lit, grad_lit = directional_gain_gradient(traj, ref, sc)
        phi, omega, _ = direction_cosines(traj, sc.bs_xy, sc.altitudes)
        phi_w, omega_w, _ = direction_cosines(ref, sc.bs_xy, sc.altitudes)
        jac = direction_cosine_jacobian(traj, sc.bs_xy, sc.altitudes)
        g, grad = directional_gain_and_grad(
            phi[..., :, None],
            omega[..., :, None],
            jac[..., None, :, :],
            phi_w[..., None, :],
            omega_w[..., None, :],
            sc.array,
        )
        np_ = sc.array.num_elements
        np.testing.assert_allclose(g, g_lit, rtol=1e-9, atol=1e-12 * np_)
        scale = np_ * 2 * math.pi * sc.array.spacing_wavelengths * max(sc.array.nx, sc.array.ny) / np.min(sc.altitudes)
        np.testing.assert_allclose(grad, grad_lit, rtol=1e-7, atol=1e-10 * scale)
        kk = np.arange(sc.num_uavs)
        np.testing.assert_allclose(g[0][..., kk, kk], np_, rtol=1e-13)  # on the peak: g = Np ...
        np.testing.assert_allclose(grad[0][..., kk, kk, :], 0.0, atol=1e-12 * scale)  # ... and a zero gradient


def test_closed_form_gain_against_codebook_beams(rng, random_scenario, random_plan):
    """directional_gain_and_grad with the codebook as the fixed beams (the sensing use)."""
    from coisac_env.physics import beam_gains, codebook_cosines

    sc = random_scenario(rng, num_uavs=2, num_bs=2)
    traj = random_plan(rng, sc)[0]
    phi, omega, _ = direction_cosines(traj, sc.bs_xy, sc.altitudes)
    jac = direction_cosine_jacobian(traj, sc.bs_xy, sc.altitudes)
    pb, ob = codebook_cosines(sc)
    g, grad = directional_gain_and_grad(phi[..., None], omega[..., None], jac[..., None, :, :], pb, ob, sc.array)
    np.testing.assert_allclose(g, beam_gains(phi, omega, sc), rtol=1e-12, atol=1e-14)

    def s_of(t):
        p, o, _ = direction_cosines(t, sc.bs_xy, sc.altitudes)
        return beam_gains(p, o, sc)

    for k in range(2):
        for d in range(2):
            fd = central_difference(s_of, traj, k, d)
            np.testing.assert_allclose(grad[:, :, k, :, d], fd[:, :, k], rtol=1e-5, atol=1e-9 * sc.array.num_elements)


def _fejer_derivative_sum(x: float, n: int, u: float) -> float:
    """dF/dx = 2 Re(conj(S) dS/dx), S = sum_i exp(j u i x), by explicit summation."""
    s = sum(complex(math.cos(u * i * x), math.sin(u * i * x)) for i in range(n))
    ds = sum(1j * u * i * complex(math.cos(u * i * x), math.sin(u * i * x)) for i in range(n))
    return 2.0 * (s.conjugate() * ds).real


@pytest.mark.parametrize("n", [1, 2, 3, 5, 8])
@pytest.mark.parametrize("d_over_lambda", [0.5, 0.7, 1.3])
def test_fejer_derivative_matches_sums_and_finite_differences(n, d_over_lambda):
    u = 2 * math.pi * d_over_lambda
    lobes = [2 * math.pi * k / u for k in (-2, -1, 0, 1, 2)]
    offsets = [0.0, 1e-12, -1e-9, 1e-7, -9e-7, 1.9e-6, 2.1e-6, -5e-6, 1e-5, 1e-4, -1e-3, 1e-2, 0.05]
    x = np.array([c + o for c in lobes for o in offsets] + list(np.linspace(-2.0, 2.0, 77)))
    got = fejer_derivative(x, n, u)
    ref = np.array([_fejer_derivative_sum(v, n, u) for v in x])
    scale = u * n**3  # the size of dF/dx away from the peaks
    np.testing.assert_allclose(got, ref, rtol=1e-6, atol=1e-9 * scale)
    # Central differences of F itself (step small against the lobe width 2 pi / (n u)).
    h = 1e-6
    fd = (fejer(x + h, n, u) - fejer(x - h, n, u)) / (2 * h)
    np.testing.assert_allclose(got, fd, rtol=1e-4, atol=1e-7 * scale)
    fd_sum = np.array([(fejer_sum(v + h, n, u) - fejer_sum(v - h, n, u)) / (2 * h) for v in x])
    np.testing.assert_allclose(got, fd_sum, rtol=1e-4, atol=1e-7 * scale)


def test_fejer_derivative_vanishes_on_lobe_peaks_and_has_the_right_sign():
    n, u = 6, 2 * math.pi * 0.9
    peaks = np.array([2 * math.pi * k / u for k in (-1, 0, 1)])
    np.testing.assert_allclose(fejer_derivative(peaks, n, u), 0.0, atol=1e-9)
    # Just right of a peak F decreases, just left it increases.
    assert np.all(fejer_derivative(peaks + 1e-3, n, u) < 0)
    assert np.all(fejer_derivative(peaks - 1e-3, n, u) > 0)
