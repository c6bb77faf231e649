"""The environments under a random ``scenario.channel`` (docs/channels.md, "In the environments").

References: :func:`coisac_env.physics.channels.draw_channel` (the realization the env must
draw), :func:`coisac_env.physics.stochastic.draw_metrics` (the physics' rates and MI of a plan
under one draw, as ``evaluate_draws`` computes them) and the paper-model envs themselves.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import coisac_env  # noqa: F401  (registers CoISAC-v0)
from coisac_env.allocation import optimize_comm_power
from coisac_env.errors import InputError
from coisac_env.parallel_env import CoISACParallelEnv
from coisac_env.physics.channels import draw_channel, draw_variates
from coisac_env.physics.channels.csi import estimated_gains
from coisac_env.physics.stochastic import draw_metrics
from coisac_env.scenario import get_scenario
from coisac_env.sim import Simulator
from coisac_env.vec import CoISACVecEnv
from coisac_env.vector import CoISACVectorEnv

CHANNELS = {
    "rician-elevation": {"model": "rician", "k_factor_db": 3.0, "k_factor_90_db": 15.0},
    "3gpp": {"model": "3gpp-uma-av"},
    "csi": {"csi_error_m": 4.0},
    "swerling-1": {"swerling": 1},
    "swerling-2": {"swerling": 2},
    "3gpp+csi+swerling-1": {"model": "3gpp-uma-av", "csi_error_m": 2.0, "swerling": 1},
    "rician+swerling-2": {"model": "rician", "swerling": 2},
}


def small(channel: dict | None = None, **fields):
    sc = get_scenario("paper-1", mi_min_bits=30.0).with_overrides(num_slots=10, duration_s=40.0, **fields)
    return sc if channel is None else sc.with_overrides(channel=channel)


@pytest.fixture(scope="module")
def oracle_plan():
    """The AO-SCA oracle's plan of a 10-slot paper-1 (planned on the paper's model)."""
    from optimizer import solve

    return solve(small(), "proposed", max_iter=1, search="none").plan


def _replay(plan, channel, seed, redraw="slot"):
    """Replay ``plan`` (trajectory, delta, powers) through CoISAC-v0 under ``channel``:
    (env, per-slot rates (N, K), per-slot MI (N,))."""
    sc = plan.scenario.with_overrides(channel=channel)
    env = gym.make("CoISAC-v0", scenario=sc, replay=plan, replay_mode="full", channel_redraw=redraw).unwrapped
    env.reset(seed=seed)
    rates, mis = [], []
    for _ in range(sc.num_slots):
        _, _, _, _, info = env.step(env.action_space.sample() * 0)
        rates.append(info["rate_per_uav"])
        mis.append(info["mi_slot_bits"])
    return env, np.array(rates), np.array(mis)


@pytest.mark.parametrize("name", CHANNELS)
def test_replayed_plan_reports_the_physics_numbers_of_its_draw(oracle_plan, name):
    """The env's realization is draw_channel of the episode's trajectory with the reset seed's
    generator, and its rates and MI are draw_metrics' (evaluate_draws' per-draw numbers) for it."""
    seed = 11
    env, rates, mis = _replay(oracle_plan, CHANNELS[name], seed)
    sc = env.sim.scenario
    plan = oracle_plan
    draw = env.sim.channel_draw(0)
    ref = draw_channel(plan.trajectory, sc, np.random.default_rng(seed))
    for got, want in zip(draw, ref, strict=True):
        assert (got is None) == (want is None)
        if want is not None:
            np.testing.assert_allclose(got, want, rtol=1e-12, atol=0)
    sense = plan.sensing_power.reshape(sc.num_slots, sc.num_bs, -1)
    ref_rate, ref_mi = draw_metrics(sc, plan.trajectory, plan.delta, plan.comm_power, sense, ref)
    np.testing.assert_allclose(rates, ref_rate, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(mis, ref_mi, rtol=1e-9, atol=1e-12)
    # the draw changes the numbers (the test would pass on the paper's model otherwise)
    nominal = plan.evaluate()
    assert not (np.allclose(rates.sum(), nominal.sum_rate) and np.allclose(mis.sum(), nominal.radar_mi))


def test_episode_redraw_holds_the_random_numbers(oracle_plan):
    """channel_redraw="episode": one set of random numbers, applied at each slot's geometry."""
    seed = 4
    channel = {"model": "rician", "k_factor_db": 6.0, "swerling": 1}  # K constant: |h|^2 constant too
    env, rates, _ = _replay(oracle_plan, channel, seed, redraw="episode")
    sc = env.sim.scenario
    draw = env.sim.channel_draw(0)
    first = draw_channel(oracle_plan.trajectory[:1], sc, np.random.default_rng(seed))
    np.testing.assert_allclose(draw.link_gain, np.broadcast_to(first.link_gain, draw.link_gain.shape), rtol=1e-12)
    np.testing.assert_array_equal(draw.target_gain, np.broadcast_to(first.target_gain, draw.target_gain.shape))
    # 3GPP: the LoS variates and shadowing are held, the states and losses follow the distances
    channel = {"model": "3gpp-uma-av"}
    env, _, _ = _replay(oracle_plan, channel, seed, redraw="episode")
    sc = env.sim.scenario
    v = draw_variates((1,), sc, np.random.default_rng(seed))
    full = draw_channel(oracle_plan.trajectory, sc, np.random.default_rng(0))  # shapes only
    held = v._replace(
        los_uniform=np.broadcast_to(v.los_uniform, full.link_gain.shape),
        shadow_normal=np.broadcast_to(v.shadow_normal, full.link_gain.shape),
    )
    from coisac_env.physics.channels import apply_variates

    ref = apply_variates(held, oracle_plan.trajectory, sc)
    np.testing.assert_allclose(env.sim.channel_draw(0).link_gain, ref.link_gain, rtol=1e-12)
    assert np.ptp(env.sim.channel_draw(0).link_gain, axis=0).max() > 0  # it does follow the geometry


@pytest.mark.parametrize("redraw", ["slot", "episode"])
def test_same_seed_same_realization(redraw):
    sc = small({"model": "3gpp-uma-av", "swerling": 2})
    runs = []
    for seed in (3, 3, 4):
        env = gym.make("CoISAC-v0", scenario=sc, channel_redraw=redraw, power="uniform").unwrapped
        env.reset(seed=seed)
        rewards = [env.step(np.full(env.action_space.shape, 0.3, dtype=np.float32))[1] for _ in range(sc.num_slots)]
        runs.append((env.sim.channel_draw(0), rewards))
    (a, ra), (b, rb), (c, rc) = runs
    for x, y, z in zip(a, b, c, strict=True):
        if x is not None:
            np.testing.assert_array_equal(x, y)
            assert not np.array_equal(x, z)
    assert ra == rb and ra != rc


def test_paper_model_is_unchanged_by_the_option():
    """The paper's model draws nothing: the same transitions and the same generator stream."""
    sc = small()
    out = []
    for redraw in ("slot", "episode"):
        env = gym.make("CoISAC-v0", scenario=sc, channel_redraw=redraw, randomize=True).unwrapped
        obs, _ = env.reset(seed=9)
        steps = [env.step(np.linspace(-1, 1, env.action_space.shape[0]).astype(np.float32)) for _ in range(5)]
        out.append((obs, steps, env.np_random.random(), env.sim.channel_draw(0)))
    (o1, s1, g1, d1), (o2, s2, g2, d2) = out
    np.testing.assert_array_equal(o1, o2)
    assert g1 == g2 and d1 is None and d2 is None
    for (ob1, r1, *_), (ob2, r2, *_) in zip(s1, s2, strict=True):
        np.testing.assert_array_equal(ob1, ob2)
        assert r1 == r2


@pytest.mark.parametrize("power", ["optimized", "uniform"])
def test_compiled_slot_with_a_draw_equals_the_python_path(power, monkeypatch):
    """Link, leg and Swerling I factors through slot_physics: bit for bit the Python path's."""
    sc = small({"model": "3gpp-uma-av", "swerling": 1})
    sims = [Simulator(sc, n_envs=3, power=power) for _ in range(2)]
    monkeypatch.setattr(sims[1], "_fast_slot", lambda delta: None)
    for sim in sims:
        sim.reset(rngs=[np.random.default_rng(i) for i in range(3)])
    rng = np.random.default_rng(0)
    for _ in range(sc.num_slots):
        vel = rng.uniform(-30, 30, (3, sc.num_uavs, 2))
        delta = rng.uniform(0, 1, 3)
        assert sims[0]._channel_compiled()
        r0, r1 = sims[0].step(vel, delta), sims[1].step(vel, delta)
        for a, b in zip(r0, r1, strict=True):
            np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(sims[0].history_comm, sims[1].history_comm)
    np.testing.assert_array_equal(sims[0].history_sense, sims[1].history_sense)


def test_csi_error_allocates_on_the_estimates_and_rates_on_the_true_channel():
    sc = small({"model": "rician", "csi_error_m": 5.0})
    sim = Simulator(sc, n_envs=2)
    sim.reset(rngs=[np.random.default_rng(1), np.random.default_rng(2)])
    pos0 = sim.pos.copy()
    sim.step(np.zeros((2, sc.num_uavs, 2)), np.full(2, 0.2))
    d = sim.channel_draw(1)
    est = d.beam_traj[0]  # BS m's estimates of every UAV, (M, K, 2)
    assert np.abs(est - pos0[1][None]).max() > 0.5
    believed = estimated_gains(est, sc, sim.bs[1], d.link_gain[0])
    want, _ = optimize_comm_power(believed[None], sc.p_comm_max_w, sc.noise_uav_w, iterations=sim.comm_iterations,
                                  num_starts=sim.comm_starts)  # fmt: skip
    np.testing.assert_array_equal(sim.history_comm[1, 0], want[0])
    # the rates are those of the true (mispointed) channel under these powers
    traj = pos0[1][None]
    rate, _ = draw_metrics(sc, traj, np.array([0.2]), want, sim.history_sense[1, :1],
                           d._replace(link_gain=d.link_gain[:1], beam_traj=d.beam_traj[:1], leg_gain=None))  # fmt: skip
    np.testing.assert_allclose(sim.history_rate[1, 0], rate[0], rtol=1e-12)


def test_zero_csi_error_is_perfect_csi():
    """Estimates at the true positions: the allocator's gains are the perfect-CSI gains bit for
    bit, so the powers are too; the mispointed-beam rates equal the perfect ones (1e-12)."""
    base = {"model": "rician", "k_factor_db": 2.0}
    sims = []
    for ch in (base, {**base, "csi_error_m": 3.0}):
        sim = Simulator(small(ch), n_envs=2)
        sim.reset(rngs=[np.random.default_rng(5), np.random.default_rng(6)])  # the fading numbers come first
        sims.append(sim)
    sims[1]._variates.csi_normal[:] = 0.0  # error 0: the CSI path with estimates = true positions
    rng = np.random.default_rng(3)
    sc = sims[0].scenario
    for _ in range(sc.num_slots):
        vel, delta = rng.uniform(-30, 30, (2, sc.num_uavs, 2)), rng.uniform(0, 1, 2)
        a, b = sims[0].step(vel, delta), sims[1].step(vel, delta)
        assert not sims[1]._channel_compiled()
        np.testing.assert_allclose(a.sum_rate, b.sum_rate, rtol=1e-12)
        np.testing.assert_array_equal(a.mi_bits, b.mi_bits)
    np.testing.assert_array_equal(sims[0].history_comm, sims[1].history_comm)
    from coisac_env.physics.comm import channel_gains
    from coisac_env.physics.geometry import slot_geometry

    pos = sims[0].history_traj[:, 3]
    link = sims[0].channel_draw(0).link_gain[3]
    true = channel_gains(pos[:1], sc, slot_geometry(pos[:1], sc), link_gain=link[None])
    est = np.broadcast_to(pos[0][None], (sc.num_bs, sc.num_uavs, 2))
    np.testing.assert_array_equal(estimated_gains(est, sc, None, link), true[0])


def test_latest_safe_shield_under_a_fluctuating_target():
    """Paper model: the budget V(q^I, 0) is met whatever the actions (the guarantee, unchanged).
    Swerling I: the shield plans on the nominal echo, so the realized MI can miss it."""
    rng = np.random.default_rng(0)
    results = {}
    for name, channel in (("paper", None), ("swerling", {"swerling": 1})):
        sc = small(channel)
        probe = Simulator(sc, mi_shield="latest", power="uniform")
        budget = 0.999 * float(probe.mi_backup_bits()[0])  # at the guarantee's edge: no slack
        sim = Simulator(sc, n_envs=8, mi_shield="latest", mi_min_bits=budget, power="uniform")
        sim.reset(rngs=[np.random.default_rng(i) for i in range(8)])
        for _ in range(sc.num_slots):
            sim.step(rng.uniform(-30, 30, (8, sc.num_uavs, 2)), rng.uniform(0, 0.2, 8))
        results[name] = sim.mi_remaining()
    assert np.all(results["paper"] == 0.0)
    # the fluctuating echo: E[log2(1 + rho x)] < log2(1 + x) (Jensen), so the nominal plan falls short
    assert np.any(results["swerling"] > 0.0)


def test_vec_and_parallel_envs_draw_the_gym_envs_realization():
    sc = small({"model": "rician", "swerling": 1})
    seed = 21
    gym_draws = []
    for i in range(3):
        env = gym.make("CoISAC-v0", scenario=sc, power="uniform").unwrapped
        env.reset(seed=seed + i)
        env.step(np.zeros(env.action_space.shape, dtype=np.float32))
        gym_draws.append(env.sim.channel_draw(0))
    vec = CoISACVecEnv(3, scenario=sc, power="uniform", channel_redraw="slot")
    vec.seed(seed)
    vec.reset()
    vec.step(np.zeros((3, 2 * sc.num_uavs + 1), dtype=np.float32))
    gvec = CoISACVectorEnv(3, scenario=sc, power="uniform", channel_redraw="slot")
    gvec.reset(seed=seed)
    gvec.step(np.zeros((3, 2 * sc.num_uavs + 1), dtype=np.float32))
    par = CoISACParallelEnv(scenario=sc, power="uniform")
    par.reset(seed=seed)
    par.step({a: np.zeros(par.action_space(a).shape, dtype=np.float32) for a in par.agents})
    for i in range(3):
        np.testing.assert_array_equal(vec.sim.channel_draw(i).link_gain[0], gym_draws[i].link_gain[0])
        np.testing.assert_array_equal(gvec.sim.channel_draw(i).target_gain[0], gym_draws[i].target_gain[0])
    np.testing.assert_array_equal(par.sim.channel_draw(0).target_gain[0], gym_draws[0].target_gain[0])


def test_bad_channel_redraw_is_refused():
    with pytest.raises(InputError, match="channel_redraw"):
        gym.make("CoISAC-v0", channel_redraw="never")
    with pytest.raises(InputError, match="channel_redraw"):
        CoISACVecEnv(2, channel_redraw=1)
    with pytest.raises(InputError, match="channel_redraw"):
        Simulator(small(), channel_redraw="Slot")


@pytest.mark.parametrize("channel", [{"model": "3gpp-uma-av", "swerling": 1}, {"model": "rician", "csi_error_m": 3.0,
                                                                             "swerling": 2}])  # fmt: skip
def test_played_episodes_under_randomized_layouts_report_their_draws_numbers(channel):
    """Random actions, randomized start/end points and BS layouts (per environment), the
    compiled path (first channel) and the Python path (second): every episode's rates and MI
    are draw_metrics' of its own realization on its own scenario."""
    from coisac_env.sim import Randomizer

    sc = small(channel)
    sim = Simulator(sc, n_envs=3, randomizer=Randomizer(bs=True))
    sim.reset(rngs=[np.random.default_rng(40 + i) for i in range(3)])
    assert not np.array_equal(sim.bs[0], sim.bs[1])
    rng = np.random.default_rng(1)
    for _ in range(sc.num_slots):
        sim.step(rng.uniform(-30, 30, (3, sc.num_uavs, 2)), rng.uniform(0, 1, 3))
    for e in range(3):
        plan = sim.episode_plan(e)
        sense = plan.sensing_power.reshape(sc.num_slots, sc.num_bs, -1)
        rate, mi = draw_metrics(plan.scenario, plan.trajectory, plan.delta, plan.comm_power, sense,
                                sim.channel_draw(e))  # fmt: skip
        np.testing.assert_allclose(sim.history_rate[e], rate, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(sim.history_mi[e], mi, rtol=1e-9, atol=1e-12)
