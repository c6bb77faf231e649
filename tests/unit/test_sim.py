"""The slot-level simulator: shield, slot mapping, plans, MI shield, replay."""

from __future__ import annotations

import numpy as np
import pytest

from coisac_env.plan import straight_plan
from coisac_env.scenario import get_scenario
from coisac_env.sim import Randomizer, Simulator, project_two_discs

SC = get_scenario("paper-1")


def test_project_two_discs_is_feasible_and_keeps_inside_points():
    rng = np.random.default_rng(0)
    ca = rng.uniform(-10, 10, size=(500, 2))
    ra = rng.uniform(0.5, 5, size=500)
    d = rng.uniform(0, 1, size=500) * 2 * ra
    ang = rng.uniform(0, 2 * np.pi, size=500)
    cb = ca + np.stack([np.cos(ang), np.sin(ang)], -1) * d[:, None]
    rb = np.maximum(d - ra, 0) + rng.uniform(0, 3, size=500)
    p = ca + rng.normal(0, 8, size=(500, 2))
    out = project_two_discs(p, ca, ra, cb, rb)
    assert np.all(np.linalg.norm(out - ca, axis=-1) <= ra * (1 + 1e-9) + 1e-9)
    assert np.all(np.linalg.norm(out - cb, axis=-1) <= rb * (1 + 1e-9) + 1e-9)
    inside = (np.linalg.norm(p - ca, axis=-1) <= ra) & (np.linalg.norm(p - cb, axis=-1) <= rb)
    np.testing.assert_array_equal(out[inside], p[inside])
    # a projection is never farther than any feasible sample point
    t = rng.uniform(0, 1, size=(500, 1))
    feasible = ca + (cb - ca) * np.minimum(ra / np.maximum(d, 1e-12), 1)[:, None] * t
    ok = np.linalg.norm(feasible - cb, axis=-1) <= rb
    dist_out = np.linalg.norm(out - p, axis=-1)
    assert np.all(dist_out[ok] <= np.linalg.norm(feasible - p, axis=-1)[ok] + 1e-9)


@pytest.mark.parametrize("seed", range(6))
def test_any_actions_give_start_end_speed_feasible_episodes(seed):
    rng = np.random.default_rng(seed)
    sim = Simulator(SC, n_envs=3, power="uniform", randomizer=Randomizer() if seed % 2 else None)
    sim.reset(rngs=[np.random.default_rng(seed + i) for i in range(3)])
    scale = [1.0, 100.0, 1e6][seed % 3]
    for _ in range(SC.num_slots):
        res = sim.step(rng.normal(0, scale * SC.v_max_mps, size=(3, 3, 2)), rng.uniform(-1, 2, size=3))
    assert res.done.all()
    for e in range(3):
        plan = sim.episode_plan(e)
        np.testing.assert_array_equal(plan.trajectory[0], sim.start[e])
        np.testing.assert_array_equal(plan.trajectory[-1], sim.end[e])
        bad = [v.constraint for v in plan.evaluate().violations]
        assert not {"start", "end", "speed", "comm_power", "sensing_energy", "delta"} & set(bad), bad


def test_slot_mapping_and_last_velocity_ignored():
    sim = Simulator(SC, power="uniform")
    v = np.array([[[25.0, 0.0], [25.0, 0.0], [25.0, 0.0]]])
    res = sim.step(v, np.array([0.1]))
    assert res.slot[0] == 0
    np.testing.assert_allclose(sim.history_traj[0, 0], SC.start_xy)
    np.testing.assert_allclose(sim.pos[0], SC.start_xy + [SC.max_step_m, 0.0])
    for _ in range(SC.num_slots - 2):
        sim.step(v, np.array([0.1]))
    np.testing.assert_array_equal(sim.pos[0], SC.end_xy)
    sim.step(v * 1e3, np.array([0.1]))
    np.testing.assert_array_equal(sim.pos[0], SC.end_xy)
    with pytest.raises(RuntimeError):
        sim.step(v, np.array([0.1]))


@pytest.mark.parametrize("power", ["optimized", "uniform"])
def test_episode_plan_reproduces_totals(power):
    rng = np.random.default_rng(4)
    sim = Simulator(SC, n_envs=2, power=power)
    for _ in range(SC.num_slots):
        sim.step(rng.uniform(-30, 30, size=(2, 3, 2)), rng.uniform(0, 0.5, size=2))
    for e in range(2):
        ev = sim.episode_plan(e).evaluate()
        assert abs(ev.sum_rate - sim.total_rate[e]) <= 1e-9 * max(1.0, abs(ev.sum_rate))
        assert abs(ev.radar_mi - sim.mi_bits[e]) <= 1e-9 * max(1.0, ev.radar_mi)
        np.testing.assert_allclose(ev.rate_per_uav, sim.history_rate[e], rtol=1e-12, atol=1e-12)


def test_unfinished_episode_plan_after_a_reset_ignores_the_earlier_episode():
    """Resets leave the history arrays as they are; the plan of a partly played episode still
    evaluates to that episode's totals so far (its unplayed slots hold zero powers and delta)."""
    rng = np.random.default_rng(5)
    sim = Simulator(SC, n_envs=1)
    for _ in range(SC.num_slots):  # a full earlier episode fills the whole history
        sim.step(rng.uniform(-30, 30, size=(1, 3, 2)), rng.uniform(0.2, 0.6, size=1))
    sim.reset()
    for _ in range(5):
        sim.step(rng.uniform(-30, 30, size=(1, 3, 2)), rng.uniform(0.2, 0.6, size=1))
    plan = sim.episode_plan(0)
    ev = plan.evaluate()
    assert plan.extra["episode"]["slots_played"] == 5
    assert np.all(plan.delta[5:] == 0) and np.all(plan.comm_power[5:] == 0) and np.all(plan.sensing_power[5:] == 0)
    assert abs(ev.sum_rate - sim.total_rate[0]) <= 1e-9 * max(1.0, abs(ev.sum_rate))
    assert abs(ev.radar_mi - sim.mi_bits[0]) <= 1e-9 * max(1.0, ev.radar_mi)


@pytest.mark.parametrize("power", ["optimized", "uniform"])
def test_mi_shield_meets_budget_with_zero_delta(power):
    sim = Simulator(SC, power=power, mi_shield=True)
    for _ in range(SC.num_slots):
        res = sim.step(np.full((1, 3, 2), [25.0, 0.0]), np.zeros(1))
    assert res.mi_shortfall_bits[0] == 0.0
    assert sim.mi_bits[0] >= SC.mi_min_bits


def test_replay_full_reproduces_plan():
    plan = straight_plan(SC)
    sim = Simulator(SC, replay=plan, replay_mode="full")
    for _ in range(SC.num_slots):
        sim.step(np.zeros((1, 3, 2)), np.zeros(1))
    ev = plan.evaluate()
    assert abs(sim.total_rate[0] - ev.sum_rate) <= 1e-9 * ev.sum_rate
    assert abs(sim.mi_bits[0] - ev.radar_mi) <= 1e-9 * ev.radar_mi
    np.testing.assert_array_equal(sim.history_traj[0], plan.trajectory)


def test_randomizer_is_valid_and_reproducible():
    r = Randomizer(bs=True)
    for seed in range(20):
        a = r.draw(SC, np.random.default_rng(seed))
        b = r.draw(SC, np.random.default_rng(seed))
        for x, y in zip(a, b, strict=True):
            np.testing.assert_array_equal(x, y)
        start, end, bs = a
        # Scenario validation checks separation of starts and ends and reachability of ends
        SC.with_overrides(start_m=start.tolist(), end_m=end.tolist(), bs_positions_m=bs.tolist())


def test_batched_bs_randomization_gives_each_env_its_layout_and_plan():
    """Each environment of a batch draws its own BS layout; its episode plan carries it and
    evaluates to the episode's totals, which equal a single simulator's with the same draw."""
    rngs = [np.random.default_rng(s) for s in (7, 8, 9)]
    sim = Simulator(SC, n_envs=3, randomizer=Randomizer(bs=True))
    sim.reset(rngs=rngs)
    assert not np.array_equal(sim.bs[0], sim.bs[1]) and not np.array_equal(sim.bs[0], SC.bs_xy)
    single = Simulator(SC, n_envs=1, randomizer=Randomizer(bs=True))
    single.reset(rngs=np.random.default_rng(8))
    np.testing.assert_array_equal(single.bs[0], sim.bs[1])
    rng = np.random.default_rng(0)
    for _ in range(SC.num_slots):
        v, d = rng.uniform(-30, 30, size=(3, 3, 2)), rng.uniform(0.1, 0.6, size=3)
        sim.step(v, d)
        single.step(v[1:2], d[1:2])
    np.testing.assert_array_equal(sim.history_rate[1], single.history_rate[0])
    for e in range(3):
        plan = sim.episode_plan(e)
        np.testing.assert_array_equal(plan.scenario.bs_xy, sim.bs[e])
        ev = plan.evaluate()
        assert abs(ev.sum_rate - sim.total_rate[e]) <= 1e-9 * ev.sum_rate
        assert abs(ev.radar_mi - sim.mi_bits[e]) <= 1e-9 * max(1.0, ev.radar_mi)


def test_capacity_is_the_shields_backup_value_or_the_full_backup_bound():
    sc = get_scenario("paper-2")
    sim = Simulator(sc, mi_shield=True)
    # at the start nothing is cached: the full bound over every backup rule
    np.testing.assert_allclose(sim.capacity_bits(), sim.mi_backup_bits(), rtol=1e-12)
    for _ in range(5):
        sim.step(np.full((1, sc.num_uavs, 2), 12.0), np.zeros(1))
        cap, full = sim.capacity_bits(), sim.mi_backup_bits()
        assert 0 < cap[0] <= full[0] * (1 + 1e-12)  # one backup rule's value: a lower bound
    assert np.isnan(sim.capacity_bits(np.zeros(1, dtype=bool))[0])
    sim.reset()
    np.testing.assert_allclose(sim.capacity_bits(), sim.mi_backup_bits(), rtol=1e-12)


def test_unit_mi_is_the_physics_mi_at_full_delta_with_uniform_powers():
    from coisac_env.allocation import uniform_sensing_power
    from coisac_env.physics.sensing import sensing_coefficients, sensing_sinr, slot_mi

    sc = get_scenario("paper-2")
    sim = Simulator(sc)
    coef = sensing_coefficients(np.asarray(sc.start_xy, dtype=float)[None], sc)
    ones = np.ones((1, 1))
    want = slot_mi(sensing_sinr(coef, uniform_sensing_power(ones, sc)), ones)[0, 0]
    assert sim.unit_mi_bits()[0] == pytest.approx(want, rel=1e-9)
