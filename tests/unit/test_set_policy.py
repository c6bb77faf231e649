"""The K/M/N-agnostic set policy (agents/set_policy.py): one network for every K and M,
equivariant over the UAVs, invariant to the BS order, padding that changes nothing."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from agents.set_policy import (
    ScenarioSampler,
    SetLayout,
    SetNet,
    SetPolicy,
    SetVecEnv,
    check_set_env_options,
    make_set_ppo,
    set_features,
)
from coisac_env.errors import InputError
from coisac_env.scenario import get_scenario
from coisac_env.sim import Simulator

BASE = get_scenario("paper-1")


def _scenario(k: int, m: int, seed: int = 0):
    return ScenarioSampler(BASE, k=(k,), m=(m,)).draw(np.random.default_rng(seed))


def _inputs(b: int, k: int, m: int, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    uav = torch.rand(b, k, 6, generator=g)
    bs = torch.rand(b, m, 2, generator=g)
    glob = torch.rand(b, 4, generator=g)
    return uav, bs, glob


@pytest.fixture(scope="module")
def net():
    torch.manual_seed(0)
    n = SetNet()
    # larger output weights than the near-zero initialization, so that the checks below see real outputs
    with torch.no_grad():
        for p in (n.head_v.weight, n.head_d.weight):
            p.normal_(0, 0.5)
    return n.eval()


def test_one_policy_runs_on_every_k_and_m(net):
    policy = SetPolicy(net, env_kwargs={"mi_shield": False, "power": "uniform"})
    for k in (2, 3, 4):
        for m in (2, 3, 4):
            sc = _scenario(k, m, seed=10 * k + m)
            plan, spent = policy.run_episode(sc)
            assert plan.trajectory.shape == (sc.num_slots, k, 2) and plan.comm_power.shape[1:] == (m, k)
            ev = plan.evaluate()
            assert np.isfinite(ev.sum_rate) and ev.sum_rate > 0
            assert not [v for v in ev.violations if v.constraint in ("start", "end", "speed", "separation")]
            assert spent > 0


def test_other_n_runs_too(net):
    sc = _scenario(3, 2).with_overrides(num_slots=20, duration_s=40.0, mi_min_bits=30.0)
    assert Simulator(sc, power="uniform", mi_shield=True).mi_backup_bits()[0] >= 30.0  # reachable
    plan, _ = SetPolicy(net, env_kwargs={"mi_shield": True, "power": "uniform"}).run_episode(sc)
    assert plan.evaluate().radar_mi >= sc.mi_min_bits * (1 - 1e-6)


@pytest.mark.parametrize(("k", "m"), [(3, 3), (4, 2), (2, 4)])
def test_equivariant_over_uavs_and_invariant_over_bs_order(net, k, m):
    uav, bs, glob = _inputs(5, k, m, seed=k * m)
    ones_u, ones_b = torch.ones(5, k), torch.ones(5, m)
    with torch.no_grad():
        vel, delta, value = net(uav, bs, glob, ones_u, ones_b)
        perm_u, perm_b = torch.randperm(k), torch.randperm(m)
        vel_p, delta_p, value_p = net(uav[:, perm_u], bs[:, perm_b], glob, ones_u, ones_b)
    torch.testing.assert_close(vel_p, vel[:, perm_u], rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(delta_p, delta, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(value_p, value, rtol=1e-5, atol=1e-6)
    assert vel.abs().max() > 1e-3  # not a trivially constant output


def test_outputs_depend_on_the_bs_layout(net):
    """Invariance is to the order only: moving one BS changes the actions."""
    uav, bs, glob = _inputs(2, 3, 3)
    ones_u, ones_b = torch.ones(2, 3), torch.ones(2, 3)
    with torch.no_grad():
        a = net(uav, bs, glob, ones_u, ones_b)[0]
        bs2 = bs.clone()
        bs2[:, 0] += 0.3
        b = net(uav, bs2, glob, ones_u, ones_b)[0]
    assert (a - b).abs().max() > 1e-4


def test_padding_changes_nothing(net):
    """The padded flat observation (SetLayout, masks) gives the unpadded network's outputs."""
    layout = SetLayout(k_max=5, m_max=6)
    sim = Simulator(_scenario(3, 2), n_envs=2, power="uniform")
    uav, bs, glob = set_features(sim)
    obs = torch.as_tensor(layout.pack(uav, bs, glob))
    with torch.no_grad():
        padded = net(*layout.unpack(obs))
        tensors = (torch.as_tensor(x) for x in (uav, bs, glob))
        plain = net(*tensors, torch.ones(2, 3), torch.ones(2, 2))
    torch.testing.assert_close(padded[0][:, :3], plain[0], rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(padded[1], plain[1], rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(padded[2], plain[2], rtol=1e-5, atol=1e-6)
    with pytest.raises(InputError, match="exceed"):
        SetLayout(k_max=2, m_max=6).pack(uav, bs, glob)


def test_features_are_translation_invariant_and_normalized():
    sc = _scenario(3, 3)
    moved = sc.with_overrides(
        start_m=(np.array(sc.start_m) + [1000.0, -500.0]).tolist(),
        end_m=(np.array(sc.end_m) + [1000.0, -500.0]).tolist(),
        bs_positions_m=(np.array(sc.bs_positions_m) + [1000.0, -500.0]).tolist(),
    )
    net = SetNet().eval()
    outs = []
    for s in (sc, moved):
        uav, bs, glob = (torch.as_tensor(x) for x in set_features(Simulator(s, power="uniform")))
        with torch.no_grad():
            outs.append(net(uav, bs, glob, torch.ones(1, 3), torch.ones(1, 3)))
    torch.testing.assert_close(outs[0][0], outs[1][0], rtol=1e-4, atol=1e-5)
    glob = set_features(Simulator(sc, power="uniform"))[2][0]
    np.testing.assert_allclose(glob, [1.0, 1.0, 0.2, 0.0], rtol=1e-6)  # full time and budget to go at reset


def _numpy_features(sim):
    """The features' formula as numpy (the reference of the compiled set_inputs)."""
    sc, n_slots = sim.scenario, sim.num_slots
    length = sc.max_step_m * (n_slots - 1)
    left = (n_slots - 1 - sim.slot).astype(float)
    reach = left * sc.max_step_m
    dist = np.linalg.norm(sim.end - sim.pos, axis=-1)
    used = np.where(reach[:, None] > 0, dist / np.maximum(reach[:, None], 1e-300), 0.0)
    uav = np.concatenate([sim.pos / length, sim.end / length, np.clip(used, 0, 1)[..., None],
                          (sim.last_rate / 20.0)[..., None]], axis=-1)  # fmt: skip
    ttg = left / (n_slots - 1)
    budget = sim.mi_remaining() / sim.mi_min_bits if sim.mi_min_bits > 0 else np.zeros(sim.n_envs)
    pace = np.clip(budget / np.maximum(ttg, 1.0 / (n_slots - 1)), 0.0, 5.0) / 5.0
    glob = np.stack([ttg, np.clip(budget, 0, 1), pace, sim.last_delta], axis=-1)
    return uav.astype(np.float32), (sim.bs / length).astype(np.float32), glob.astype(np.float32)


@pytest.mark.parametrize("k, m, mi", [(3, 2, None), (1, 4, None), (4, 3, 0.0), (2, 1, 250.0)])
def test_compiled_features_equal_the_numpy_formula_bit_for_bit(k, m, mi):
    sc = _scenario(k, m)
    sim = Simulator(sc, n_envs=3, power="uniform", mi_shield=True, mi_min_bits=mi)
    rng = np.random.default_rng(k + 10 * m)

    def same():
        for a, b in zip(set_features(sim), _numpy_features(sim), strict=True):
            assert a.dtype == np.float32 and a.shape == b.shape and a.flags.c_contiguous and a.flags.writeable
            np.testing.assert_array_equal(a, b)

    for _ in range(sc.num_slots):  # every slot: the last one (no reach left), then past the end
        same()
        sim.step(rng.uniform(-1, 1, (3, k, 2)) * sc.v_max_mps, rng.uniform(0, 1, 3))
    same()
    sim.pos[0, 0, 0], sim.mi_bits[1] = np.nan, np.inf  # not numbers propagate the same way
    same()


def test_sampler_draws_valid_scenarios_of_the_requested_sizes():
    s = ScenarioSampler(BASE, k=(2, 4), m=(3,), mi_range=(50.0, 60.0), crossing=True)
    rng = np.random.default_rng(3)
    for _ in range(20):
        sc = s.draw(rng)
        assert sc.num_uavs in (2, 4) and sc.num_bs == 3 and 50.0 <= sc.mi_min_bits <= 60.0


@pytest.mark.parametrize(
    ("opts", "match"),
    [({"randomize": {"k": [2, 9]}}, r"randomize\.k"), ({"randomize": {"q": 1}}, r"randomize\.q"),
     ({"randomize": {"mi": [5, 1]}}, r"randomize\.mi"), ({"randomize": 3}, "randomize"),
     ({"mi_shield": "maybe"}, "mi_shield")],
)  # fmt: skip
def test_set_env_options_are_checked(opts, match):
    with pytest.raises(InputError, match=match):
        check_set_env_options(opts)


def test_set_env_options_defaults():
    out = check_set_env_options({"randomize": True, "mi_shield": True})
    assert out["randomize"] == {"k": [2, 3, 4], "m": [2, 3, 4], "mi": [40.0, 120.0], "crossing": False}


def test_ppo_on_the_set_vec_env_learns_a_few_steps():
    env = SetVecEnv(2, BASE, ScenarioSampler(BASE), mi_shield=False, power="uniform")
    env.seed(0)
    model = make_set_ppo(env, seed=0, hp={"n_steps": 32, "batch_size": 32, "n_epochs": 1})
    before = [p.detach().clone() for p in model.policy.parameters()]
    model.learn(64)
    after = list(model.policy.parameters())
    assert any(not torch.equal(a, b) for a, b in zip(before, after, strict=True))
    policy = SetPolicy(model.policy.mlp_extractor.net, env_kwargs={"power": "uniform"})
    plan, _ = policy.run_episode(_scenario(4, 4))
    assert plan.trajectory.shape[1] == 4
