"""The simulator's shields: latest-safe MI pacing and the separation shield (issue 14)."""

from __future__ import annotations

import numpy as np
import pytest

from coisac_env import _step_kernels as kernels
from coisac_env.errors import InputError
from coisac_env.scenario import get_scenario
from coisac_env.sim import Randomizer, Simulator, mi_shield_mode

P1, P2 = get_scenario("paper-1"), get_scenario("paper-2")


def _scenarios():
    """(label, scenario, budget): the presets at several budgets (paper-2 R150 the tight one),
    a K = 2 and a K = 4 variant and two randomized layouts with moved BSs."""
    out = [("paper-1 R100", P1, 100.0), ("paper-2 R150", P2, 150.0), ("paper-1 R60", P1, 60.0)]
    out.append(("K=2", P1.with_overrides(start_m=[[0, 0], [0, 150]], end_m=[[500, 0], [500, 200]],
                                         altitude_m=[80, 80]), 80.0))  # fmt: skip
    out.append(("K=4", P1.with_overrides(start_m=[[0, 0], [0, 150], [0, -150], [0, 75]],
                                         end_m=[[500, 0], [500, 200], [500, -200], [500, 100]],
                                         altitude_m=[80, 80, 80, 80]), 120.0))  # fmt: skip
    for seed in (3, 4):
        start, end, bs = Randomizer(bs=True).draw(P1, np.random.default_rng(seed))
        out.append((f"random-{seed}", P1.with_overrides(start_m=start.tolist(), end_m=end.tolist(),
                                                         bs_positions_m=bs.tolist()), 100.0))  # fmt: skip
    return out


def _run(sim, policy, rng):
    """Play one episode of every environment; returns the per-slot separation shortfalls (N, E)."""
    sep = []
    for n in range(sim.num_slots):
        vel, delta = policy(sim, n, rng)
        sep.append(sim.step(vel, delta).separation_m)
    return np.array(sep)


def _random(sim, n, rng):
    return rng.uniform(-30, 30, size=sim.pos.shape), rng.uniform(0, 0.05, size=sim.n_envs)


def _away(sim, n, rng):
    """Fly away from the BS centroid at full speed, never sense (the worst case for the budget)."""
    away = sim.pos - sim.bs.mean(axis=1, keepdims=True)
    away /= np.maximum(np.linalg.norm(away, axis=-1, keepdims=True), 1e-9)
    return 25.0 * away, np.zeros(sim.n_envs)


def _together(sim, n, rng):
    """Every UAV toward the UAVs' centroid (the worst case for separation)."""
    return 25.0 * (sim.pos.mean(axis=1, keepdims=True) - sim.pos), np.zeros(sim.n_envs)


@pytest.mark.parametrize(("label", "sc", "budget"), _scenarios(), ids=[s[0] for s in _scenarios()])
def test_latest_safe_shield_meets_every_reachable_budget(label, sc, budget):
    """Random and adversarial policies always meet the budget with the shield on, whenever a
    backup reaches it from the start (checked first: the shield's precondition)."""
    rng = np.random.default_rng(1)
    for policy in (_random, _away):
        sim = Simulator(sc, n_envs=3, power="uniform", mi_min_bits=budget, mi_shield=True)
        assert np.all(sim.mi_backup_bits() >= budget), label
        _run(sim, policy, rng)
        assert np.all(sim.mi_bits >= budget * (1 - 1e-6)), (label, policy.__name__, sim.mi_bits)
        for e in range(sim.n_envs):
            ev = sim.episode_plan(e).evaluate()
            assert ev.radar_mi >= budget * (1 - 1e-6)
            assert not [v for v in ev.violations if v.constraint in ("radar_mi", "start", "end", "speed", "delta")]


def test_latest_safe_shield_meets_the_budget_with_the_optimized_allocator():
    sim = Simulator(P2, n_envs=2, mi_min_bits=150.0, mi_shield="latest")
    _run(sim, _random, np.random.default_rng(5))
    assert np.all(sim.mi_bits >= 150.0 * (1 - 1e-6))


def test_latest_safe_shield_does_not_front_load():
    """With delta = 0 actions the old pacing senses from slot 0 on; the latest-safe shield
    leaves the early slots alone while the rest of the mission can still collect the budget."""
    straight = np.broadcast_to([25.0 / 2, 0.0], (1, 3, 2))
    runs = {}
    for mode in ("paced", "latest"):
        sim = Simulator(P1, mi_min_bits=60.0, mi_shield=mode)
        for _ in range(P1.num_slots):
            sim.step(straight, np.zeros(1))
        runs[mode] = sim
        assert sim.mi_bits[0] >= 60.0 * (1 - 1e-6)
    assert runs["paced"].history_delta[0, 0] > 0.5
    d = runs["latest"].history_delta[0]
    first = int(np.argmax(d > 0))
    assert first >= P1.num_slots // 2 and np.all(d[:first] == 0)
    # and it spends no more than it must: the budget with less than 1 % to spare
    assert runs["latest"].mi_bits[0] <= 60.0 * 1.01


def test_paced_mode_keeps_the_old_share_rule():
    """``paced``: need = remaining / ceil(0.5 (N - n)), delta = min(1, need / m1) when the
    policy's delta is 0 (m1 recomputed independently from the physics)."""
    from coisac_env.allocation import optimize_sensing_power
    from coisac_env.physics.geometry import codebook_directions, slot_geometry
    from coisac_env.physics.sensing import sensing_coefficients, sensing_sinr, slot_mi

    sim = Simulator(P1, mi_min_bits=60.0, mi_shield="paced")
    pos = sim.pos.copy()
    res = sim.step(np.zeros((1, 3, 2)), np.zeros(1))
    coef = sensing_coefficients(pos, P1, codebook_directions(P1), slot_geometry(pos, P1))
    ones = np.ones(1)
    m1 = slot_mi(sensing_sinr(coef, optimize_sensing_power(coef, ones, P1, exact_value=False)[0]), ones)[0]
    expected = min(1.0, 60.0 / np.ceil(0.5 * P1.num_slots) / m1)
    assert res.delta[0] == pytest.approx(expected, rel=1e-12)


@pytest.mark.parametrize("value", ["yes", 1, None, "Latest"])
def test_mi_shield_mode_rejects_other_values(value):
    with pytest.raises(InputError, match="mi_shield"):
        mi_shield_mode(value)
    with pytest.raises(InputError, match="mi_shield"):
        Simulator(P1, mi_shield=value)


@pytest.mark.parametrize(("value", "mode"), [(True, "latest"), (False, "off"), ("paced", "paced"), ("off", "off")])
def test_mi_shield_mode_names(value, mode):
    assert mi_shield_mode(value) == mode


# --- separation -------------------------------------------------------------------------------


def _pair_distances(traj, alt):
    """(N, pairs) 3-D distances of a trajectory (N, K, 2), brute force."""
    k = traj.shape[1]
    out = []
    for i in range(k):
        for j in range(i + 1, k):
            out.append(np.sqrt(np.sum((traj[:, i] - traj[:, j]) ** 2, axis=-1) + (alt[i] - alt[j]) ** 2))
    return np.stack(out, axis=-1)


@pytest.mark.parametrize(("label", "sc", "budget"), _scenarios(), ids=[s[0] for s in _scenarios()])
def test_separation_shield_keeps_d_min_under_random_and_converging_actions(label, sc, budget):
    rng = np.random.default_rng(2)
    for policy in (_random, _together):
        sim = Simulator(sc, n_envs=3, power="uniform", mi_min_bits=budget)
        sep = _run(sim, policy, rng)
        assert np.all(sep <= 1e-9), (label, policy.__name__, sep.max())
        for e in range(sim.n_envs):
            plan = sim.episode_plan(e)
            d = _pair_distances(plan.trajectory, sc.altitudes)
            assert d.min() >= sc.d_min_m * (1 - 1e-6), (label, policy.__name__, d.min())
            ev = plan.evaluate()
            assert not [v for v in ev.violations if v.constraint in ("separation", "start", "end", "speed")]


def test_separation_shield_with_the_mi_shield_overriding_motion():
    """The MI shield's backup moves pass through the separation shield too."""
    sim = Simulator(P2, n_envs=2, power="uniform", mi_min_bits=150.0, mi_shield=True)
    sep = _run(sim, _together, np.random.default_rng(0))
    assert np.all(sep <= 1e-9)
    assert np.all(sim.mi_bits >= 150.0 * (1 - 1e-6))


def test_unshielded_converging_actions_do_break_d_min():
    """The test above can fail: without the shield the same actions violate D_min."""
    sim = Simulator(P1, n_envs=1, power="uniform", separation_shield=False)
    assert _run(sim, _together, None).max() > 0


def test_separation_shield_has_no_effect_when_proposals_keep_d_min():
    """Bitwise the same episode with and without the shield when the proposals are separated."""
    runs = []
    for flag in (True, False):
        sim = Simulator(P1, n_envs=2, mi_min_bits=60.0, mi_shield=True, separation_shield=flag)
        rng = np.random.default_rng(9)
        for _ in range(P1.num_slots):
            # parallel headings, slightly perturbed: the lanes stay 150 m apart
            vel = np.broadcast_to([20.0, 0.0], sim.pos.shape) + rng.uniform(-2, 2, size=sim.pos.shape)
            res = sim.step(vel, rng.uniform(0, 0.2, size=2))
            assert np.all(res.separation_m == 0)
        runs.append(sim)
    a, b = runs
    for name in ("history_traj", "history_delta", "history_comm", "history_sense", "history_mi"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))


def test_separate_positions_kernel_against_a_brute_force_check():
    """Random close proposals: the result keeps every pair >= hreq, stays in each UAV's
    feasible discs, and separated proposals come back bitwise unchanged."""
    rng = np.random.default_rng(4)
    step, left = 25.0, 10
    hreq = np.full((4, 4), 20.0)
    np.fill_diagonal(hreq, 0.0)
    work = np.empty((4, 2))
    fixed = 0
    for _ in range(1000):
        pos = rng.uniform(0, 80, size=(4, 2))
        if _pair_distances(pos[None], np.zeros(4)).min() < 20.0:
            continue  # the guarantee assumes separated current positions
        end = pos + rng.uniform(-100, 100, size=(4, 2))
        q = pos + rng.uniform(-step, step, size=(4, 2)) * 0.7
        q0 = q.copy()
        res = kernels.separate_positions(q, pos, end, left, step, hreq, 50, work)
        d = _pair_distances(q[None], np.zeros(4)).min()
        if _pair_distances(q0[None], np.zeros(4)).min() >= 20.0:
            np.testing.assert_array_equal(q, q0)
        else:
            fixed += 1
        assert res == 0.0 and d >= 20.0 * (1 - 1e-9)
        assert np.all(np.linalg.norm(q - pos, axis=-1) <= step * (1 + 1e-9) + 1e-9)
        assert np.all(np.linalg.norm(q - end, axis=-1) <= left * step * (1 + 1e-9) + 1e-9)
    assert fixed > 30


def test_the_best_backup_shortcut_changes_nothing():
    """Trying last step's best backup first gives bitwise the episode of always trying all three."""

    class AllBackups(Simulator):
        def _backup_mi(self, envs, first, first_slot, only=None):
            total, paths = super()._backup_mi(envs, first, first_slot)
            return (total.max(axis=1, keepdims=True), paths) if only is not None else (total, paths)

    runs = []
    for cls in (Simulator, AllBackups):
        sim = cls(P2, n_envs=3, power="uniform", mi_min_bits=150.0, mi_shield=True)
        _run(sim, _random, np.random.default_rng(11))
        runs.append(sim)
    for name in ("history_traj", "history_delta", "history_sense", "history_mi"):
        np.testing.assert_array_equal(getattr(runs[0], name), getattr(runs[1], name))
