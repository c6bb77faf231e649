"""The inner allocator: optimized comm power vs a cvxpy SCA multi-start, never below uniform."""

from __future__ import annotations

import cvxpy as cp
import numpy as np
import pytest

from coisac_env.allocation import (
    comm_objective,
    optimize_comm_power,
    optimize_sensing_power,
    project_capped_simplex,
    sensing_objective,
    support_patterns,
    uniform_comm_power,
    uniform_sensing_power,
)
from coisac_env.physics.comm import channel_gains, comm_sinr
from coisac_env.physics.sensing import sensing_coefficients
from coisac_env.scenario import get_scenario

SC = get_scenario("paper-1")


def _positions(rng: np.random.Generator, count: int) -> np.ndarray:
    """Random separated UAV positions over the paper's area (a third of them clustered)."""
    out = []
    while len(out) < count:
        pos = rng.uniform([-50, -250], [550, 300], size=(SC.num_uavs, 2))
        if len(out) % 3 == 0:
            pos = pos[0] + rng.normal(0, 30, size=pos.shape)
        d = np.linalg.norm(pos[:, None] - pos[None], axis=-1) + 1e9 * np.eye(SC.num_uavs)
        if d.min() >= SC.d_min_m:
            out.append(pos)
    return np.array(out)


def _sca_reference(gains, p_max, noise, starts, iters=30):
    """cvxpy SCA of sum_k log(T_k) - log(I_k), -log(I_k) linearized, from several starts (noise-normalized)."""
    m, k, _ = gains.shape
    g = gains / noise
    off = g * (1 - np.eye(k))
    eta = cp.Variable((m, k), nonneg=True)
    best = -np.inf
    for x0 in starts:
        x = np.array(x0, dtype=float)
        for _ in range(iters):
            i0 = 1 + np.einsum("mki,mi->k", off, x)
            obj = sum(
                cp.log(1 + cp.sum(cp.multiply(g[:, q, :], eta))) - (1 + cp.sum(cp.multiply(off[:, q, :], eta))) / i0[q]
                for q in range(k)
            )
            prob = cp.Problem(cp.Maximize(obj), [cp.sum(eta, axis=1) <= p_max])
            try:
                prob.solve(solver=cp.CLARABEL)
            except cp.SolverError:
                try:
                    prob.solve(solver=cp.SCS)
                except cp.SolverError:
                    break
            if eta.value is None:
                break
            new = np.maximum(eta.value, 0.0)
            done = np.max(np.abs(new - x)) < 1e-7 * p_max
            x = new
            if done:
                break
        best = max(best, float(comm_objective(gains, x, noise)))
    return best


def test_comm_objective_matches_physics():
    rng = np.random.default_rng(1)
    gains = channel_gains(_positions(rng, 5), SC)
    eta = rng.uniform(0, 3, size=(5, SC.num_bs, SC.num_uavs))
    ref = np.log2(1 + comm_sinr(gains, eta, SC.noise_uav_w)).sum(-1)
    np.testing.assert_allclose(comm_objective(gains, eta, SC.noise_uav_w), ref, rtol=1e-12)


def test_projection_is_feasible_and_idempotent():
    rng = np.random.default_rng(2)
    x = rng.normal(0, 8, size=(200, 3, 4))
    p = project_capped_simplex(x, 10.0)
    assert np.all(p >= 0) and np.all(p.sum(-1) <= 10.0 * (1 + 1e-12))
    np.testing.assert_allclose(project_capped_simplex(p, 10.0), p, atol=1e-12)


@pytest.mark.filterwarnings("ignore::UserWarning")
def test_optimized_comm_within_one_percent_of_cvxpy_and_never_below_uniform():
    rng = np.random.default_rng(0)
    pos = _positions(rng, 24)
    gains = channel_gains(pos, SC)  # (S, M, K, K): one slot per sample
    p_max, noise = SC.p_comm_max_w, SC.noise_uav_w
    eta, val = optimize_comm_power(gains, p_max, noise)  # the env's defaults, batched
    assert np.all(eta >= 0) and np.all(eta.sum(-1) <= p_max * (1 + 1e-9))
    np.testing.assert_allclose(val, comm_objective(gains, eta, noise), rtol=1e-12)
    uniform = comm_objective(gains, uniform_comm_power(gains, p_max), noise)
    assert np.all(val >= uniform - 1e-12)
    patterns = support_patterns(SC.num_bs, SC.num_uavs, p_max)
    for s in range(len(pos)):
        g = gains[s]
        scores = comm_objective(g, patterns, noise)
        starts = [uniform_comm_power(g, p_max), *patterns[np.argsort(-scores)[:3]]]
        starts += [p_max * rng.dirichlet(np.ones(SC.num_uavs + 1), size=SC.num_bs)[:, :-1] for _ in range(2)]
        ref = _sca_reference(g, p_max, noise, starts)
        assert val[s] >= 0.99 * ref, (s, val[s], ref)


def test_sensing_power_budget_and_never_below_uniform():
    rng = np.random.default_rng(3)
    pos = _positions(rng, 6)
    coef = sensing_coefficients(pos, SC)  # (S, M, B) signal
    delta = np.array([0.0, 1e-4, 0.05, 0.2, 0.7, 1.0])
    eta, val = optimize_sensing_power(coef, delta, SC)
    uniform = uniform_sensing_power(delta, SC)
    assert np.all(eta >= 0)
    energy = delta[:, None] * eta.sum(-1)
    assert np.all(energy <= SC.num_beams * SC.p_sense_max_w * (1 + 1e-9))
    np.testing.assert_allclose(val, sensing_objective(coef, eta), rtol=1e-12)
    assert np.all(val >= sensing_objective(coef, uniform) - 1e-12)


def test_sensing_waterfilling_is_optimal_without_interference():
    """One BS (no cross terms): water-filling is the exact optimum of a concave problem."""
    sc = SC.with_overrides(bs_positions_m=[[150.0, 250.0]])
    pos = np.array([[100.0, 200.0], [120.0, 100.0], [300.0, 260.0]])
    coef = sensing_coefficients(pos, sc)
    delta = np.array(0.3)
    eta, val = optimize_sensing_power(coef, delta, sc, rounds=1)
    x = cp.Variable(sc.num_beams, nonneg=True)
    a = coef.signal[0] / coef.noise_w
    prob = cp.Problem(cp.Maximize(cp.sum(cp.log(1 + cp.multiply(a, x))) / np.log(2)), [cp.sum(x) <= 112 * 10 / 0.3])
    prob.solve(solver=cp.CLARABEL)
    assert val >= prob.value * (1 - 1e-4)


def _sorted_waterfill(levels: np.ndarray, budget: float) -> np.ndarray:
    """Textbook water-filling: sort, the largest prefix whose level stays below the water."""
    srt = np.sort(levels)
    mu = (budget + np.cumsum(srt)) / np.arange(1, len(srt) + 1)
    count = int(np.sum(mu > srt))
    return np.maximum(mu[count - 1] - levels, 0.0)


@pytest.mark.parametrize("seed", range(8))
def test_newton_waterfilling_matches_the_sorted_one(seed):
    """The kernel's sort-free water-filling against the textbook one, levels spread over 40
    decades (beams without signal have huge levels) and budgets from tiny to huge."""
    from coisac_env._allocation_kernels import _waterfill_row

    rng = np.random.default_rng(seed)
    levels = 10.0 ** rng.uniform(-8, 32, size=rng.integers(1, 200))
    for budget in (1e-9, 1e-3, 1.0, 1e3, 1e9):
        out = np.empty_like(levels)
        _waterfill_row(levels, budget, out)
        ref = _sorted_waterfill(levels, budget)
        np.testing.assert_allclose(out, ref, rtol=1e-9, atol=1e-12 * budget)
        assert out.sum() == pytest.approx(budget, rel=1e-9)
