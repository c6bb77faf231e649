"""Finite-difference checks of the gradients the optimizer's trajectory block uses."""

import numpy as np
import pytest

from coisac_env.physics import channel_gains, sensing_coefficients
from coisac_env.physics.gradients import mrt_directional_gain_and_grad, mrt_gain_and_grad, radar_terms_and_grad
from coisac_env.plan import straight_line_trajectory
from coisac_env.scenario import get_scenario
from optimizer.blocks.trajectory import mi_and_grad


@pytest.fixture(scope="module")
def setup():
    sc = get_scenario("paper-1", num_slots=5, altitude_m=[80, 95, 70], codebook={"q": 3, "l": 4})
    rng = np.random.default_rng(1)
    traj = straight_line_trajectory(sc) + rng.normal(0, 15, (5, 3, 2))
    return sc, traj


def _fd(fun, traj, k, d, h=1e-4):
    qp, qm = traj.copy(), traj.copy()
    qp[:, k, d] += h
    qm[:, k, d] -= h
    return (fun(qp) - fun(qm)) / (2 * h)


def test_mrt_gains_match_physics_and_fd(setup):
    sc, traj = setup
    gains, d_own, d_beam = mrt_gain_and_grad(traj, sc)
    np.testing.assert_allclose(gains, channel_gains(traj, sc), rtol=1e-12)
    g, _, _ = mrt_directional_gain_and_grad(traj, sc)
    assert np.allclose(np.diagonal(g, axis1=-2, axis2=-1), sc.array.num_elements)
    for k in range(sc.num_uavs):
        for d in range(2):
            fd = _fd(lambda q: channel_gains(q, sc), traj, k, d)
            an = np.zeros_like(fd)
            an[..., k, :] += d_own[..., k, :, d]
            an[..., :, k] += d_beam[..., :, k, d]
            np.testing.assert_allclose(an, fd, rtol=1e-5, atol=1e-7 * np.abs(fd).max())


def test_radar_terms_sum_to_sensing_coefficients_and_fd(setup):
    sc, traj = setup
    terms, grad = radar_terms_and_grad(traj, sc)
    coef = sensing_coefficients(traj, sc)
    x = terms.sum(axis=-1)
    idx = np.arange(sc.num_bs)
    np.testing.assert_allclose(x[:, idx, idx, :], coef.signal, rtol=1e-10)
    x[:, idx, idx, :] = 0.0
    np.testing.assert_allclose(x, coef.cross, rtol=1e-10, atol=1e-30)
    for k in range(sc.num_uavs):
        for d in range(2):
            fd = _fd(lambda q, k=k: radar_terms_and_grad(q, sc)[0][..., k], traj, k, d)
            np.testing.assert_allclose(grad[..., k, d], fd, rtol=1e-5, atol=1e-7 * np.abs(fd).max())


def test_mi_gradient_in_trajectory(setup):
    sc, traj = setup
    rng = np.random.default_rng(2)
    delta = rng.uniform(0.1, 0.9, sc.num_slots)
    eta_s = rng.uniform(0.5, 20.0, (sc.num_slots, sc.num_bs, sc.num_beams))
    mi, grad_q, _ = mi_and_grad(sc, traj, delta, eta_s)
    from coisac_env.physics import evaluate

    comm = np.ones((sc.num_slots, sc.num_bs, sc.num_uavs))
    assert mi == pytest.approx(evaluate(sc, traj, delta, comm, eta_s, check=False).radar_mi, rel=1e-10)
    for k in range(sc.num_uavs):
        for d in range(2):
            fd = _fd(lambda q: np.array(mi_and_grad(sc, q, delta, eta_s)[0]), traj, k, d, h=1e-3)
            # the MI is a sum over slots; perturbing one coordinate in all slots sums the slot gradients
            assert grad_q[:, k, d].sum() == pytest.approx(float(fd), rel=1e-4, abs=1e-9)
